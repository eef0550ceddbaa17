"""Per-tracker storage: Kalman states as stacked arrays plus one small record per track."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from edge_app.types import Detections, Track


@dataclass
class TrackRecord:
    """Book-keeping of one track besides its Kalman state."""

    id: int
    hits: int = 1               # detections associated so far (the first included)
    hit_streak: int = 1         # consecutive frames matched, SORT's "hit_streak"
    age: int = 1                # frames since the track was created
    time_since_update: int = 0
    confirmed: bool = False
    det_index: Optional[int] = None
    score: float = 0.0
    keypoints: Optional[np.ndarray] = None
    xyz: Optional[np.ndarray] = None
    extra: dict = field(default_factory=dict)

    def mark_matched(self, det: Detections, row: int):
        self.hits += 1
        self.hit_streak += 1
        self.time_since_update = 0
        self.take(det, row)

    def take(self, det: Detections, row: int):
        """Copy the matched detection's per-person data."""
        self.det_index = int(row)
        self.score = float(det.scores[row])
        self.keypoints = None if det.keypoints is None else det.keypoints[row].copy()
        self.xyz = None if det.xyz is None else det.xyz[row].copy()


class TrackStore:
    """``mean [M, n]``, ``cov [M, n, n]`` and ``records`` kept row-aligned."""

    def __init__(self, state_size: int):
        self.mean = np.zeros((0, state_size))
        self.cov = np.zeros((0, state_size, state_size))
        self.records: list[TrackRecord] = []

    def __len__(self) -> int:
        return len(self.records)

    def add(self, mean: np.ndarray, cov: np.ndarray, records: list[TrackRecord]):
        if not records:
            return
        self.mean = np.concatenate([self.mean, mean], axis=0)
        self.cov = np.concatenate([self.cov, cov], axis=0)
        self.records.extend(records)

    def keep(self, mask: np.ndarray):
        """Drop the rows where ``mask`` is false."""
        if mask.all():
            return
        self.mean = self.mean[mask]
        self.cov = self.cov[mask]
        self.records = [r for r, k in zip(self.records, mask) if k]

    def clear(self):
        self.keep(np.zeros(len(self.records), dtype=bool))

    def predict_sort_style(self, kf, Q, area: int, area_velocity: int):
        """SORT's predict step for every track: an area about to turn negative stops
        shrinking, ages advance, a missed frame ends the hit streak, diverged states go."""
        if not len(self):
            return
        self.mean[self.mean[:, area_velocity] + self.mean[:, area] <= 0, area_velocity] = 0.0
        self.mean, self.cov = kf.predict(self.mean, self.cov, Q)
        for r in self.records:
            r.age += 1
            if r.time_since_update > 0:
                r.hit_streak = 0
            r.time_since_update += 1
            r.det_index = None
        self.keep(np.isfinite(self.mean).all(axis=1))


def make_track(rec: TrackRecord, box: np.ndarray, velocity: np.ndarray,
               embedding: Optional[np.ndarray] = None) -> Track:
    """The :class:`Track` a tracker reports for ``rec``."""
    return Track(id=rec.id, box=np.asarray(box, dtype=np.float32), score=rec.score,
                 det_index=rec.det_index, keypoints=rec.keypoints, xyz=rec.xyz,
                 velocity=np.asarray(velocity, dtype=np.float32), hits=rec.hits, age=rec.age,
                 time_since_update=rec.time_since_update, confirmed=rec.confirmed,
                 embedding=embedding)
