"""What the main loop hands the re-ID workers (runtime/reid_workers.py) and what the
trainer owns; the tracker's track lifetime the target's state machine is told."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from edge_app.reid.memory import MemoryManager
from edge_app.reid.ocbp import OnlineTrainer


@dataclass(frozen=True)
class PersonView:
    """What a worker needs to compute one person's parts (arrays are private copies)."""

    track_id: int
    box: np.ndarray
    keypoints: Optional[np.ndarray]
    feature_map: Optional[np.ndarray]   # [C, h, w]; None: the worker embeds from ``bgr``


@dataclass(frozen=True)
class Job:
    generation: int
    frame: int
    t_submit: float
    image_shape: tuple
    people: tuple
    positive: bool = False
    bgr: Optional[np.ndarray] = None


@dataclass
class _TrainState:
    """What the trainer owns for the current generation."""

    generation: Optional[int] = None
    memory: Optional[MemoryManager] = None
    trainer: Optional[OnlineTrainer] = None
    pending: int = 0
    seen: int = 0


def track_lifetime_s(tracking) -> float:
    """How long the configured tracker keeps a track that finds no detection (s)."""
    sec = getattr(tracking, tracking.tracker, None)
    for key in ("max_age_s", "max_lost_s"):
        if hasattr(sec, key):
            return float(getattr(sec, key))
    if hasattr(sec, "max_age"):             # SORT: frames; one loop period each
        return float(sec.max_age) * float(getattr(sec, "frame_period_s", 0.2))
    return 0.0
