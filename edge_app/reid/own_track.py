"""The target's own track jumping onto someone else (the tracker's ID switch).

The tracker coasts an unmatched track on its prediction with a covariance that grows while
it is unseen, so after a long coast it may be matched to a detection of another person who
walks past where the target was hidden (PETS09-S2L1: a walker passing in front of the sign
the target stood behind). The state machine would then follow that person as the target
and train the model and the appearance gallery on them.

Whenever the target's own track is matched again after at least one frame unmatched, the
detection is compared with where the people who could be there are predicted to be: the
target (its last trusted sightings, the constant-velocity prediction of
:class:`~edge_app.reid.evidence.Evidence`) and every other track the tracker may still keep
hidden (unmatched now, last seen within the tracker's max age), each predicted the same way
from its own sightings. When another hidden person's prediction is nearer the detection than
``own_jump_ratio`` x the target's, the detection is better explained by that person: the
track is *suspect*. A suspect track is shown to the state machine as unmatched (no
sighting, no training sample, no gallery descriptor, no re-identification candidate) until
a frame where it stands inside the target's predicted gate (``Evidence.predicted_gate``)
within ``handover_s`` of the last trusted sighting and no hidden person explains it better.
The rule needs positions only (no descriptors): it holds on any detector.

A false alarm must not be a loss for good: the gate takes a suspect track back only within
``handover_s``, and a hidden person who stays near the target for longer would keep it
masked while the target walks on it. With ``own_suspect_candidate`` the suspect track is
also scored as an ordinary re-identification candidate (:meth:`candidates`, :meth:`scoring_view`)
under the model's full track-level evidence (it was born before the loss, so it never
qualifies as a clear candidate); re-identified, it is the target's again (:meth:`adopt`).
No threads.
"""
from __future__ import annotations

import collections
from dataclasses import replace
from typing import Optional

from edge_app.reid.evidence import _gate_distance, _ground


class OwnTrackGuard:
    """Per track: its recent sightings; for the target: whether its track is suspect."""

    def __init__(self, ts, cap: int = 512):
        self.s = ts
        self.cap = cap
        self._seen: dict = {}       # track id -> deque of sightings (t, xyz or None, foot px, px per m)
        self._last_step: dict = {}  # track id -> the step it was last matched
        self.suspect: Optional[int] = None   # the target's track id shown unmatched
        self.jumped = False                  # this step flagged a jump
        self.jumps = 0
        self._suspect_matched = False        # the suspect track is matched to a detection this step

    def mask(self, tracks) -> list:
        """``tracks`` with the suspect track shown unmatched (``det_index`` None)."""
        if self.suspect is None:
            return list(tracks)
        return [replace(tr, det_index=None) if tr.id == self.suspect and tr.det_index is not None else tr
                for tr in tracks]

    def scoring_view(self, tracks) -> list:
        """``tracks`` as re-identification candidates: with ``own_suspect_candidate`` the suspect
        track is shown matched (a candidate like any other), else :meth:`mask`'s view."""
        return list(tracks) if self.s.own_suspect_candidate else self.mask(tracks)

    def candidates(self, target_id: Optional[int]) -> list:
        """The suspect track as a model candidate this step (``[id]`` or ``[]``): it is the
        target's (``target_id``) and matched, with ``own_suspect_candidate`` on."""
        ok = self.s.own_suspect_candidate and self._suspect_matched and self.suspect == target_id
        return [self.suspect] if ok and self.suspect is not None else []

    def adopt(self, track_id: int, step: int) -> None:
        """``track_id`` was re-identified as the target at ``step``: no longer suspect, and its
        next match is no re-match after a coast (the jump check does not run at once again)."""
        if self.suspect == track_id:
            self.suspect = None
        self._last_step[track_id] = step

    def screen(self, tracks, t: Optional[float], step: int, target_id: Optional[int], evidence, own: set,
               lifetime_s: float) -> list:
        """One frame (``step``, at ``t`` s): check the target's track (``target_id``) against
        the hidden others, record every other matched track, return :meth:`mask`'s view.
        ``evidence``: the state machine's Evidence (the target's trusted sightings); ``own``:
        the target's track ids this generation; ``lifetime_s``: the tracker's max age."""
        self.jumped = False
        vis = {tr.id: tr for tr in tracks if tr.det_index is not None}
        cand = vis.get(target_id) if target_id is not None else None
        self._suspect_matched = self.suspect is not None and self.suspect in vis
        if t is not None and cand is not None and evidence.history:
            if self.suspect == target_id:
                if self._back(cand, t, evidence, vis, own, lifetime_s):
                    self.suspect = None
            elif self._last_step.get(target_id, step - 1) < step - 1 and self._explained(
                    cand, t, evidence, vis, own, lifetime_s):
                self.suspect, self.jumped = target_id, True
                self.jumps += 1
        if t is not None:
            for i, tr in vis.items():
                if i == self.suspect:
                    continue   # a suspect track's sightings are not the target's
                rec = self._seen.setdefault(i, collections.deque(maxlen=64))
                rec.append((t,) + _ground(tr, self.s.person_height_m))
                while len(rec) > 2 and t - rec[0][0] > self.s.velocity_window_s + 1e-9:
                    rec.popleft()
                self._last_step[i] = step
            self._bound()
        return self.mask(tracks)

    def _explained(self, cand, t: float, evidence, vis: dict, own: set, lifetime_s: float) -> bool:
        """Whether a hidden other's prediction is nearer ``cand`` than ``own_jump_ratio`` x
        the target's (module doc)."""
        d_own = evidence.gate_distance(cand, t)
        if d_own is None:
            return False
        for i, rec in self._seen.items():
            if i in vis or i in own or not rec or t - rec[-1][0] > lifetime_s + 1e-9:
                continue
            if _gate_distance(list(rec), cand, t, self.s.person_height_m) < self.s.own_jump_ratio * d_own:
                return True
        return False

    def _back(self, cand, t: float, evidence, vis: dict, own: set, lifetime_s: float) -> bool:
        """Whether the suspect track is the target's again (module doc)."""
        return (t - evidence.history[-1][0] <= self.s.handover_s + 1e-9 and evidence.predicted_gate(cand, t)
                and not self._explained(cand, t, evidence, vis, own, lifetime_s))

    def _bound(self) -> None:
        if len(self._seen) > self.cap:   # tracker ids are never reused: the least recently seen go first
            for i in sorted(self._seen, key=lambda k: self._seen[k][-1][0] if self._seen[k] else -1.0)[
                    :len(self._seen) - self.cap]:
                del self._seen[i]
                self._last_step.pop(i, None)
