"""The score scale of the detections a tracker has seen: score thresholds as quantiles.

Detectors do not share a score scale: MOT15's Faster R-CNN det.txt scores have a median
of 0.96, YOLO11n-pose's on the same kind of view 0.6-0.8. A threshold written as a score
(ByteTrack's 0.6 / 0.7, set for YOLOX) then means something else with each detector. A
quantile of the scores seen since the tracker's reset does not: "the lowest 20 % of this
detector's scores" is the same rule on any scale. Until ``min_count`` scores have been seen
the fallback (absolute) threshold applies.
"""
from __future__ import annotations

import numpy as np

BINS = 1000   # score resolution 0.001 over [0, 1]


class ScoreQuantiles:
    """Running histogram of detection scores in [0, 1] (constant memory, O(N) per frame)."""

    def __init__(self):
        self.reset()

    def reset(self):
        self._counts = np.zeros(BINS, dtype=np.int64)
        self.count = 0

    def add(self, scores: np.ndarray):
        s = np.clip(np.asarray(scores, dtype=np.float64), 0.0, 1.0)
        np.add.at(self._counts, np.minimum((s * BINS).astype(np.int64), BINS - 1), 1)
        self.count += len(s)

    def quantile(self, q: float) -> float:
        """Lower edge of the bin holding the ``q`` quantile of the scores seen (0.0 if none):
        the first bin below which lie more than ``q`` of them (at most all but one)."""
        if self.count == 0:
            return 0.0
        target = min(q * self.count, self.count - 1)
        return int(np.searchsorted(np.cumsum(self._counts), target, side="right")) / BINS

    def threshold(self, q: float, fallback: float, min_count: int) -> float:
        return self.quantile(q) if self.count >= min_count else fallback
