"""Linking the target's ended track to a new track by motion alone (a tracklet link).

When the tracker drops the target's track (it found no detection for its max age) and
later starts a new track, the new track is the target when the bookkeeping of who can be
where leaves no one else:

- it was born (first seen) after the target's last sighting, within reach of it:
  ``gate_margin_m + max_speed_mps * gap`` (a walker can be anywhere within that, whatever
  way it turned while hidden);
- it was born after the tracker dropped the target's own track (its max age): a track born
  while that track lived is one the tracker, which had the target's motion and appearance,
  did not take for the target, so it is neither a candidate nor counted against one
  (``lifetime_s``; the state machine passes 0 when it has the appearance guard, and then
  asks such a birth to look clearly like the target: the tracker's refusal is weak evidence
  on a crowd where its colour/CNN cost separates people poorly);
- it is the only such birth since the loss (a second one: either could be the target);
- no other person's track ended (unseen since) within the same window with the birth
  within that person's reach: a hidden known person could be the one who reappeared;
- births and losses at the image border are people walking in and out (newcomers and
  exits), neither candidates nor competitors.

This is the appearance-free linking of tracklet ends to starts (space-time feasibility and
uniqueness), written for the one target: no descriptor is needed, so it holds on any
detector; the appearance guard of the state machine applies on top where there is one.
Positions are camera-frame metres where both sightings have them, else foot points scaled
by the boxes' height (``person_height_m``). No threads.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from edge_app.reid.evidence import TrackBox, _ground, at_border, at_side, reach_m


def _dist(a: tuple, b: tuple) -> float:
    """Metres between two sightings ``(t, xyz or None, foot px, px per m)``."""
    if a[1] is not None and b[1] is not None:
        return float(np.linalg.norm(a[1] - b[1]))
    return float(np.linalg.norm(a[2] - b[2])) / max((a[3] + b[3]) / 2.0, 1e-6)


class TrackLinker:
    """First and last sightings of every track (bounded) and the link decision."""

    def __init__(self, ts, cap: int = 512):
        self.s = ts
        self.cap = cap
        self.first: dict = {}   # id -> (sighting, at the border)
        self.last: dict = {}    # id -> (sighting, at the border)
        self.birth_box: dict = {}   # id -> its box when first seen

    def observe(self, vis: dict, t: Optional[float], image_shape) -> None:
        """Record this frame's visible tracks (``vis``: id -> Track) at time ``t``."""
        if t is None:
            return
        for i, tr in vis.items():
            rec = ((t,) + _ground(tr, self.s.person_height_m), at_border(tr.box, image_shape, self.s.exit_margin,
                                                                           self.s.exit_tall_fraction))
            self.first.setdefault(i, rec)
            self.birth_box.setdefault(i, np.asarray(tr.box, np.float64))
            self.last[i] = rec
        if len(self.last) > self.cap:
            for i in sorted(self.last, key=lambda k: self.last[k][0][0])[:len(self.last) - self.cap]:
                self.last.pop(i, None)
                self.first.pop(i, None)
                self.birth_box.pop(i, None)

    def born_occluder(self, tid: int, evidence, image_shape, box=None) -> bool:
        """Whether track ``tid`` (now at ``box``) is the person who stepped in front of the target:
        born within ``occluder_s`` after the target's last sighting with a box much larger than
        the target's (:meth:`~edge_app.reid.evidence.Evidence.occluder`), and still that large now
        (or cut by a side of the image, where its width says nothing). Judged on the box it was
        born with: a moving camera approaching a hidden person makes its box grow over seconds
        (ETH-Bahnhof: 1.6 x in 4.8 s), the one who hid the target is that large at once. A track
        that shrinks to the target's size is no longer one (made scene zara01: the tracker moved
        the occluder's track onto the target as it came out)."""
        first, born = self.first.get(tid), self.birth_box.get(tid)
        if first is None or born is None or evidence.last_t is None:
            return False
        gap = first[0][0] - evidence.last_t
        if not (0.0 < gap <= self.s.occluder_s and evidence.occluder(TrackBox(born), image_shape)):
            return False
        if box is None or image_shape is None:
            return True
        return at_side(box, image_shape, self.s.exit_margin) or \
            evidence.occluder(TrackBox(np.asarray(box, np.float64)), image_shape)

    def births_in_reach(self, lost: tuple, own: set, excluded: set, window_s: float) -> list:
        """``[(id, first sighting)]`` of the tracks born after ``lost`` within its reach (module doc)."""
        t0 = lost[0]
        return [(i, s) for i, (s, edge) in self.first.items()
                if i not in own and i not in excluded and not edge
                and t0 < s[0] <= t0 + window_s and _dist(s, lost) <= reach_m(self.s, s[0] - t0)]

    def candidate(self, lost: tuple, own: set, excluded: set, window_s: float, lifetime_s: float = 0.0) -> tuple:
        """``(track id or None, why)`` for the target last seen at ``lost`` (a sighting;
        ``own``: the target's track ids this generation): the one new track the rules of the
        module doc leave, ``why`` None; else None and why not (None: nobody within reach yet)."""
        t0 = lost[0]
        births = self.births_in_reach(lost, own, excluded, window_s)
        # born while the target's own track lived: the tracker, which had the target's motion and
        # appearance, did not take it for the target; such a track is neither candidate nor blocker
        eligible = [(i, s) for i, s in births if s[0] - t0 >= lifetime_s]
        if not eligible:
            return None, ("link_refused" if births else None)
        if len(eligible) > 1:
            return None, "link_ambiguous"
        tid, b = eligible[0]
        return (None, "link_competitor") if self.competitor(tid, own, window_s) else (tid, None)

    def competitor(self, tid: int, own: set, window_s: float) -> bool:
        """Whether someone else (not the target: ``own``) was last seen, hidden since, within
        ``window_s`` before track ``tid``'s birth and within reach of it: that person could be
        the one who came back."""
        b = self.first.get(tid, (None,))[0]
        if b is None:
            return False
        for i, (s, edge) in self.last.items():
            if i in own or i == tid or edge or not b[0] - window_s < s[0] < b[0]:
                continue
            if _dist(b, s) <= reach_m(self.s, b[0] - s[0]):
                return True
        return False
