"""The period between a tracker's frames, for limits set in seconds.

Frames carry time stamps (``Frame.t``); without them (or when the clock does not move
forward) the tracker's configured ``frame_period_s`` is used.
"""
from __future__ import annotations

import math
from typing import Optional

from edge_app.types import Frame


class FrameClock:
    """``period(frame)``: seconds since the previous frame's stamp (else the default)."""

    def __init__(self, default_period_s: float):
        self.default_period_s = default_period_s
        self._last_t: Optional[float] = None

    def reset(self) -> None:
        self._last_t = None

    def period(self, frame: Optional[Frame]) -> float:
        dt = self.default_period_s
        if frame is not None:
            if self._last_t is not None and frame.t > self._last_t:
                dt = frame.t - self._last_t
            self._last_t = frame.t
        return dt


def frames_in(seconds: float, period_s: float) -> int:
    """``seconds`` in whole frames of ``period_s`` (nearest)."""
    return int(round(seconds / period_s))


def frames_lasting(seconds: float, period_s: float) -> int:
    """The fewest whole frames of ``period_s`` that last ``seconds`` (0 for 0)."""
    return max(0, math.ceil(seconds / period_s - 1e-9))  # 0.12 / 0.04 is 2.9999999999999996
