"""The target stage's birth hint for the tracker (tracking.birth_hint): where the missing
target could be, so that the returner's first, low-scored detections start a track.

A tracker with a score floor for births (the demo profile's ``birth_quantile``) starts no
track on a person's first detections after a return when they score low (seen on PETS09:
0.3-0.5 for 1.6-2.6 s), and nothing can re-identify a person who has no track. Lowering
the floor everywhere costs tracking elsewhere (false tracks), so the hint lowers it only
where the target could be, and only while it is missing:

- a target is selected and is lost (past the grace ``lost_after_s``, or its own track jumped
  onto someone else), for as long as it stays lost (the model may re-identify it at any time).
  Not during the grace: the tracker still keeps the target's track then and may match it
  again; on TUD-Campus (people 250 px tall in a crowd, 25 fps) births in the grace's short
  gaps let other people's low-scored detections start tracks (HOTA 0.523 -> 0.495);
- not after it was last seen at the image border (``exit_margin``), unless
  ``model_after_exit``: the motion rules and the model refuse to re-identify it there;
- the region is the plausibility test's (evidence.Evidence.plausible, without depth): foot
  points within ``gate_margin_m + max_speed_mps x time missing`` of its last box's, but at
  most ``birth_hint_max_m``: a person hidden for long is behind something near where it
  vanished (on PETS09 gt 11 and 12 came back within 0.6 m after 11-14 s), and the plausibility
  reach alone covers the whole scene after a few seconds.

Built from the state machine after the previous frame's step, for this frame's time: the
tracker runs before the target stage in a frame. No threads; no state of its own.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from edge_app.reid.evidence import reach_m
from edge_app.reid.target import LOST
from edge_app.tracking.birth_hint import BirthHint


def birth_hint(machine, t: Optional[float], image_shape) -> Optional[BirthHint]:
    """The hint for a frame at time ``t`` (s) of shape ``image_shape``, from ``machine``
    (a :class:`~edge_app.reid.target.TargetStateMachine` after the previous frame's step);
    None where the rule does not act (module doc)."""
    ts = machine.settings.target
    ev = machine.evidence
    last_t = machine.last_seen_t
    if not ts.birth_hint or machine.target_id is None or t is None or last_t is None or ev.last_box is None:
        return None
    if machine.state != LOST:
        return None   # seen, or in the grace: its own track goes on
    gap = t - last_t
    if not ts.model_after_exit and ev.left_view(image_shape, ts.exit_margin):
        return None   # walked out: newcomers walk in there, and nothing could re-identify it
    b = np.asarray(ev.last_box, np.float64)
    return BirthHint(foot=((b[0] + b[2]) / 2.0, float(b[3])), height_px=float(b[3] - b[1]),
                     reach_m=min(reach_m(ts, gap), ts.birth_hint_max_m),
                     person_height_m=ts.person_height_m)
