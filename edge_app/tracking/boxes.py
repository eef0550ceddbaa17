"""Box parameterisations used by the Kalman filters (all vectorised over rows)."""
from __future__ import annotations

import numpy as np


def xyxy_to_uvsr(b: np.ndarray) -> np.ndarray:
    """``[x1 y1 x2 y2]`` -> SORT's ``[u v s r]`` (centre, area, aspect w/h)."""
    w = b[..., 2] - b[..., 0]
    h = b[..., 3] - b[..., 1]
    return np.stack([b[..., 0] + w / 2, b[..., 1] + h / 2, w * h, w / h], axis=-1)


def uvsr_to_xyxy(x: np.ndarray) -> np.ndarray:
    """SORT's ``[u v s r]`` -> ``[x1 y1 x2 y2]``; a non-positive area gives NaN."""
    s = x[..., 2]
    r = x[..., 3]
    with np.errstate(invalid="ignore"):
        w = np.sqrt(s * r)
        h = s / w
    return np.stack([x[..., 0] - w / 2, x[..., 1] - h / 2, x[..., 0] + w / 2, x[..., 1] + h / 2], axis=-1)


def xyxy_to_xyah(b: np.ndarray) -> np.ndarray:
    """``[x1 y1 x2 y2]`` -> DeepSORT's ``[cx cy a h]`` (a = w/h)."""
    w = b[..., 2] - b[..., 0]
    h = b[..., 3] - b[..., 1]
    return np.stack([b[..., 0] + w / 2, b[..., 1] + h / 2, w / h, h], axis=-1)


def xyah_to_xyxy(x: np.ndarray) -> np.ndarray:
    """DeepSORT's ``[cx cy a h]`` -> ``[x1 y1 x2 y2]``."""
    h = x[..., 3]
    w = x[..., 2] * h
    return np.stack([x[..., 0] - w / 2, x[..., 1] - h / 2, x[..., 0] + w / 2, x[..., 1] + h / 2], axis=-1)
