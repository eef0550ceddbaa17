"""Per-tracker storage: Kalman states as stacked arrays plus one small record per track."""
from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Optional

import numpy as np

from edge_app.tracking.gallery import Gallery
from edge_app.types import Detections, Track


class TrackState(enum.Enum):
    """Where a track is in its lifecycle after a frame."""

    TENTATIVE = "tentative"   # not (yet) confirmed: not reported (except SORT's first frames)
    CONFIRMED = "confirmed"   # confirmed and matched in the last frame
    LOST = "lost"             # confirmed, unmatched in the last frame: coasting on its prediction

    @staticmethod
    def of(rec: "TrackRecord") -> "TrackState":
        if not rec.confirmed:
            return TrackState.TENTATIVE
        return TrackState.CONFIRMED if rec.time_since_update == 0 else TrackState.LOST


@dataclass
class TrackRecord:
    """Book-keeping of one track besides its Kalman state."""

    id: int                     # 0 until given (ByteTrack gives ids at confirmation)
    hits: int = 1               # detections associated so far (the first included)
    hit_streak: int = 0         # consecutive matches after the creating frame (SORT's "hit_streak")
    age: int = 1                # frames since the track was created
    time_since_update: int = 0
    confirmed: bool = False
    state: TrackState = TrackState.TENTATIVE
    det_index: Optional[int] = None
    score: float = 0.0
    keypoints: Optional[np.ndarray] = None
    xyz: Optional[np.ndarray] = None
    has_position: bool = False            # depth_sort: the state holds this person's (x, z)
    gallery: Optional[Gallery] = None     # appearance: the last descriptors
    embedding: Optional[np.ndarray] = None  # appearance: this frame's best-matching stored descriptor
    observations: Optional[object] = None   # bytetrack ORU/OCM: observation_centric.Observations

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


def make_track(rec: TrackRecord, box: np.ndarray, velocity_px: Optional[np.ndarray] = None,
               velocity_mps: Optional[np.ndarray] = None) -> Track:
    """The :class:`Track` a tracker reports for ``rec``."""
    return Track(id=rec.id, box=np.asarray(box, dtype=np.float32), score=rec.score,
                 det_index=rec.det_index, keypoints=rec.keypoints, xyz=rec.xyz,
                 velocity_px=None if velocity_px is None else np.asarray(velocity_px, dtype=np.float32),
                 velocity_mps=None if velocity_mps is None else np.asarray(velocity_mps, dtype=np.float32),
                 hits=rec.hits, age=rec.age, time_since_update=rec.time_since_update,
                 confirmed=rec.confirmed, embedding=rec.embedding)
