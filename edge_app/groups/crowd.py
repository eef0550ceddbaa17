"""Crowd indication feature (CIF) and the history of group-track ids it switches to.

CIF = size of the largest cluster connected by ``D_w`` alone (horizontal proximity in the
image). When CIF >= eta the per-frame grouping is unreliable (people overlap in the
image), so each person is grouped by the group-track id it held most often over the
previous T frames (t = -1 .. -T; this frame is not in its own history), as the REGROUP
paper keeps it. Group-track ids come from the group tracker (``record``): the confirmed
tracks a person was reported in (the authors' code records an id only once the group
matched a track; a one-frame grouping must not be frozen into the crowd), so a label
does not change when a lower-id person joins a group, and two groups that share a member
keep two labels.

Frames in which a person was in no group do not count (as in the authors' code). A person
with no group-track id in the window (a newcomer; the paper is silent, the rules are ours)
keeps this frame's grouping, ``crowd.newcomers``:

- ``apart`` (image-space detectors): it groups only with its per-frame mates that are
  newcomers too, or with a kept group that is a single person in this frame. A crowd is
  where the per-frame links are unreliable (overlapping boxes merge side-by-side groups),
  so they do not enlarge a group the history keeps; a pair that forms inside a crowd is
  still found. On the zara01 trace, joining glued two walking pairs into one track.
- ``join`` (``crowd.newcomers_metric``, the metric variant, whose links come from
  positions): it joins the kept group most of its mates hold.
"""
from __future__ import annotations

from collections import Counter, deque
from typing import Optional, Sequence

import numpy as np

from edge_app.groups.detect import largest_component_size, width_adjacency
from edge_app.groups.features import pairwise_box_features
from edge_app.groups.settings import GroupSettings


class CrowdIndicator:
    """Computes the CIF and, when crowded, the groups the history of group-track ids gives.

    Once per frame: ``assign`` (before the group tracker) then ``record`` (after it).
    """

    def __init__(self, settings: GroupSettings):
        self.settings = settings
        self._history: dict[int, deque] = {}  # person id -> (frame number, group-track id)
        self._frame = 0

    def cif(self, boxes: np.ndarray) -> int:
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        if b.shape[0] == 0:
            return 0
        # D_w depends on box widths only; the image height (kappa) does not matter here.
        f = pairwise_box_features(b, self.settings.image.reference_height, self.settings.image)
        return largest_component_size(width_adjacency(f))

    def assign(self, track_ids: Sequence[int], boxes: np.ndarray, groups: Sequence[Sequence[int]],
               window: int) -> tuple[list[np.ndarray], list[Optional[int]], bool, int]:
        """This frame's groups after the crowd rule: ``(groups, kept_ids, crowded, cif)``.

        ``groups`` (in and out) are row indices into ``track_ids`` / ``boxes``; ``window``
        is T in frames. Not crowded: the per-frame groups, unchanged. Crowded: people
        grouped by their most frequent group-track id over the last ``window`` frames
        (ties: the most recent); ``kept_ids[k]`` is the group-track id group ``k`` was
        kept under (None for a group of people without a history).
        """
        ids = [int(t) for t in track_ids]
        n_boxes = len(np.asarray(boxes).reshape(-1, 4))
        if len(ids) != n_boxes:
            raise ValueError(f"CrowdIndicator.assign: {len(ids)} track ids for {n_boxes} boxes")
        self._frame += 1
        self._forget(window)
        cif = self.cif(boxes)
        crowded = cif >= self.settings.crowd.eta
        rows = [np.asarray(g, dtype=int) for g in groups]
        if not crowded:
            return rows, [None] * len(rows), False, cif
        kept = self._place_newcomers([self._most_frequent(t, window) for t in ids], rows)
        by_label: dict = {}
        for r, lab in enumerate(kept):
            if lab is not None:
                by_label.setdefault(lab, []).append(r)
        out = sorted((np.array(v) for v in by_label.values() if len(v) >= 2), key=lambda g: int(g[0]))
        labels = [kept[int(g[0])] for g in out]
        return out, [lab if isinstance(lab, int) else None for lab in labels], True, cif

    def _place_newcomers(self, kept: list, rows: list) -> list:
        """Labels for the people without a group-track id (``kept[r]`` None) that are in a
        per-frame group: the kept group most of their mates hold ('join'; 'apart': only
        where that group is one person in this frame), else a group of this frame's own."""
        c = self.settings.crowd
        rule = c.newcomers_metric if self.settings.method == "regroup-metric" else c.newcomers
        held = Counter(k for k in kept if k is not None)  # people each kept group has here
        per_frame = {int(r): k for k, g in enumerate(rows) for r in g}
        out = list(kept)
        for r, label in enumerate(kept):
            if label is not None or r not in per_frame:
                continue
            mates = Counter(kept[m] for m in rows[per_frame[r]] if kept[m] is not None)
            join = mates.most_common(1)[0][0] if mates else None
            usable = join is not None and (rule == "join" or held[join] < 2)
            out[r] = join if usable else ("frame", per_frame[r])
        return out

    def record(self, track_ids: Sequence[int], group_track_of: dict) -> None:
        """This frame's group-track id of each person (``group_track_of``: person id ->
        group-track id; people missing from it were in no group)."""
        for t in track_ids:
            t = int(t)
            h = self._history.setdefault(t, deque())
            h.append((self._frame, group_track_of.get(t)))

    def _most_frequent(self, person: int, window: int) -> Optional[int]:
        h = self._history.get(person)
        if not h:
            return None
        recent = [g for f, g in h if f >= self._frame - window and g is not None]
        if not recent:
            return None
        counts = Counter(recent)
        best = max(counts.values())
        return next(g for g in reversed(recent) if counts[g] == best)

    def _forget(self, window: int) -> None:
        oldest = self._frame - window
        for t in list(self._history):
            h = self._history[t]
            while h and h[0][0] < oldest:
                h.popleft()
            if not h:
                del self._history[t]
