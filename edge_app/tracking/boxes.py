"""Box parameterisations used by the Kalman filters (all vectorised over rows), and the box
convention the trackers track in."""
from __future__ import annotations

from dataclasses import dataclass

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


@dataclass(frozen=True)
class BoxConvention:
    """Where the boxes a tracker tracks and reports sit on the person (``tracking.box_*``)."""

    centre: str = "box"          # "box": the detector's centre; "keypoints": the confident keypoints' mean x
    keypoint_conf: float = 0.5
    width_scale: float = 1.0

    @property
    def changes_boxes(self) -> bool:
        return self.centre != "box" or self.width_scale != 1.0

    def apply(self, boxes: np.ndarray, keypoints) -> np.ndarray:
        """``boxes [N, 4]`` x1 y1 x2 y2 in this convention: centred on the mean x of each
        person's keypoints scoring at least ``keypoint_conf`` (``centre: keypoints``; a person
        without one, or without keypoints, keeps the box's centre), the width scaled about that
        centre. Rows and heights are unchanged. Not clipped to the image: a person cut by the
        image edge is boxed about the body (as the Kalman state and MOT15's gt may leave the image)."""
        out = np.array(boxes, dtype=np.float64, copy=True).reshape(-1, 4)
        if not len(out) or not self.changes_boxes:
            return out
        cx = 0.5 * (out[:, 0] + out[:, 2])
        half = 0.5 * self.width_scale * (out[:, 2] - out[:, 0])
        if self.centre == "keypoints" and keypoints is not None:
            k = np.asarray(keypoints, dtype=np.float64).reshape(len(out), -1, 3)
            sure = k[..., 2] >= self.keypoint_conf
            n = sure.sum(axis=1)
            mean_x = np.where(sure, k[..., 0], 0.0).sum(axis=1) / np.maximum(n, 1)
            cx = np.where(n > 0, mean_x, cx)
        out[:, 0], out[:, 2] = cx - half, cx + half
        return out
