"""A birth hint: where a lost person could be, so that a detection there may start a track
its score alone would not start.

The tracker knows nothing of targets (it never imports the re-ID). The caller (the
perception step) passes a :class:`BirthHint` built from the target stage's state of the
previous frame; a tracker with a score floor for births (the appearance tracker's
``birth_quantile``) then also starts tracks from the unmatched detections the hint admits.
The region is a reach on the ground around a foot point in the image: a detection's foot
point (bottom centre of its box) within ``reach_m`` metres of ``foot``, the pixels per
metre taken from the two boxes' heights and ``person_height_m`` (the target stage's
plausibility test, so a track born here is one the target stage could re-identify).
Plain numbers only; no state.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BirthHint:
    """A reach of ``reach_m`` metres around the foot point ``foot`` (x, y px) of a box
    ``height_px`` tall, for people about ``person_height_m`` tall."""

    foot: tuple
    height_px: float
    reach_m: float
    person_height_m: float

    def admits(self, boxes: np.ndarray) -> np.ndarray:
        """``[N]`` bool: the boxes ``[N, 4]`` (x1 y1 x2 y2) whose foot point lies within the reach."""
        return feet_within(boxes, self.foot, self.height_px, self.reach_m, self.person_height_m)


def feet_within(boxes, foot, height_px: float, reach_m: float, person_height_m: float) -> np.ndarray:
    """``[N]`` bool: the boxes ``[N, 4]`` whose foot point (bottom centre) lies within ``reach_m``
    metres of ``foot`` (x, y px) of a box ``height_px`` tall, the pixels per metre taken from the
    two boxes' heights for people ``person_height_m`` tall."""
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    feet = np.stack([(b[:, 0] + b[:, 2]) / 2.0, b[:, 3]], axis=1)
    px_per_m = ((b[:, 3] - b[:, 1]) + height_px) / 2.0 / person_height_m
    dist = np.linalg.norm(feet - np.asarray(foot, np.float64), axis=1)
    return dist <= reach_m * px_per_m
