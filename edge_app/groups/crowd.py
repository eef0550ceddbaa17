"""Crowd indication feature (CIF) and the per-person group-label history it switches to.

CIF = size of the largest cluster connected by ``D_w`` alone (horizontal proximity in the
image). When CIF >= eta the per-frame grouping is unreliable (people overlap in the
image), so each person keeps the group label it held most often over the last T frames.

A label must be stable across frames without a group tracker, so a group's label is the
smallest person track id among its members.
"""
from __future__ import annotations

from collections import deque
from typing import Optional, Sequence

import numpy as np

from edge_app.groups.detect import largest_component_size, pairwise_box_features, width_adjacency
from edge_app.groups.settings import GroupSettings


class CrowdIndicator:
    """Computes the CIF and, when crowded, the history-based group assignment."""

    def __init__(self, settings: GroupSettings):
        self.settings = settings
        self._history: dict[int, deque] = {}
        self._last_seen: dict[int, int] = {}
        self._frame = 0

    def cif(self, boxes: np.ndarray) -> int:
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        if b.shape[0] == 0:
            return 0
        # D_w depends on box widths only; the image height (kappa) does not matter here.
        f = pairwise_box_features(b, self.settings.image.reference_height, self.settings.image)
        return largest_component_size(width_adjacency(f))

    def update(self, track_ids: Sequence[int], boxes: np.ndarray,
               groups: Sequence[Sequence[int]]) -> tuple[dict, bool, int]:
        """Record this frame's labels; returns ``(assignment, crowded, cif)``.

        ``groups`` are lists of row indices into ``track_ids`` / ``boxes``.
        ``assignment`` maps every track id to a group label (or None): this frame's
        grouping when not crowded; when crowded, the group label the person held most often
        over the last T frames (this one included; ties go to the most recent). Frames
        without a group do not count (as in the authors' code: a person without a group
        history keeps the per-frame grouping, so a pair that forms inside a crowd is
        found). While crowded the history records the label kept, not the per-frame one.
        """
        ids = [int(t) for t in track_ids]
        if len(ids) != len(np.asarray(boxes).reshape(-1, 4)):
            raise ValueError(f"CrowdIndicator.update: {len(ids)} track ids for "
                             f"{len(np.asarray(boxes).reshape(-1, 4))} boxes")
        self._frame += 1
        current: dict[int, Optional[int]] = {t: None for t in ids}
        for g in groups:
            members = [ids[int(i)] for i in g]
            label = min(members)
            for m in members:
                current[m] = label
        history_len = self.settings.crowd.history
        cif = self.cif(boxes)
        crowded = cif >= self.settings.crowd.eta
        assignment = {}
        for t, label in current.items():
            h = self._history.get(t)
            if h is None:
                h = self._history[t] = deque(maxlen=history_len)
            h.append(label)
            if crowded:
                # Keep the label held most often; record what was kept, so a crowd that
                # lasts longer than T/2 frames does not take over the history.
                h[-1] = assignment[t] = _most_frequent_group(h)
            else:
                assignment[t] = label
            self._last_seen[t] = self._frame
        self._forget_old(history_len)
        return assignment, crowded, cif

    def _forget_old(self, horizon: int):
        stale = [t for t, f in self._last_seen.items() if self._frame - f > horizon]
        for t in stale:
            del self._history[t], self._last_seen[t]


def _most_frequent_group(labels: deque):
    """The group label (not None) most frequent in ``labels``, the most recent on a tie;
    None when there is none (the history includes this frame's label)."""
    counts: dict = {}
    for lab in labels:
        if lab is not None:
            counts[lab] = counts.get(lab, 0) + 1
    if not counts:
        return None
    best = max(counts.values())
    return next(lab for lab in reversed(labels) if counts.get(lab) == best)


def assignment_to_groups(track_ids: Sequence[int], assignment: dict) -> list[np.ndarray]:
    """Row-index groups (>= 2 members) of the people sharing a label in ``assignment``."""
    by_label: dict = {}
    for row, t in enumerate(track_ids):
        lab = assignment.get(int(t))
        if lab is not None:
            by_label.setdefault(lab, []).append(row)
    groups = [np.array(rows) for rows in by_label.values() if len(rows) >= 2]
    groups.sort(key=lambda g: int(g[0]))
    return groups
