"""One call per frame: person tracks -> groups -> CIF -> group tracks."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from edge_app.groups.crowd import CrowdIndicator, assignment_to_groups
from edge_app.groups.detect import make_group_detector
from edge_app.groups.settings import GroupSettings
from edge_app.groups.track import GroupTracker
from edge_app.types import Group, Track


def tracks_to_arrays(tracks: Sequence[Track]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes [N, 4], camera-frame xyz [N, 3] and velocities [N, 3] m/s (NaN = unknown).

    ``Track.velocity`` of length 2 is a pixel velocity and is not used (NaN)."""
    n = len(tracks)
    boxes = np.zeros((n, 4))
    xyz = np.full((n, 3), np.nan)
    vel = np.full((n, 3), np.nan)
    for i, t in enumerate(tracks):
        boxes[i] = np.asarray(t.box, dtype=np.float64)
        if t.xyz is not None:
            xyz[i] = np.asarray(t.xyz, dtype=np.float64)
        if t.velocity is not None and len(t.velocity) == 3:
            vel[i] = np.asarray(t.velocity, dtype=np.float64)
    return boxes, xyz, vel


class GroupPipeline:
    """Group detection (``settings.method``), crowd indication and group tracking."""

    def __init__(self, settings: GroupSettings):
        self.settings = settings
        self.detector = make_group_detector(settings)
        self.crowd = CrowdIndicator(settings)
        self.tracker = GroupTracker(settings)
        self.last_cif = 0
        self.last_detected: list[list[int]] = []  # this frame's groups (track ids) after the CIF

    def update(self, tracks: Sequence[Track], image_size: Sequence[int]
               ) -> tuple[list[Group], dict[int, int], bool]:
        """Returns ``(groups, person_group: track id -> group id, crowded)``.

        All ``tracks`` given are grouped; pass only the ones the frame reports."""
        tracks = list(tracks)
        if not self.settings.enabled:
            self.last_detected = []
            return [], {}, False
        boxes, xyz, vel = tracks_to_arrays(tracks)
        ids = [int(t.id) for t in tracks]
        rows = self.detector.detect(boxes, image_size, xyz=xyz, velocities=vel)
        assignment, crowded, self.last_cif = self.crowd.update(ids, boxes, rows)
        if crowded:
            rows = assignment_to_groups(ids, assignment)
        self.last_detected = [[ids[i] for i in g] for g in rows]
        groups = self.tracker.update(self.last_detected, tracks)
        person_group = {m: g.id for g in groups for m in g.members}
        return groups, person_group, crowded
