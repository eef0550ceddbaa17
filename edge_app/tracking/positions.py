"""Each person's camera-frame position (x, y, z) from a depth image and pose keypoints.

Depth: the median of the torso keypoints' depths (shoulders and hips above a confidence;
each keypoint's depth is the median of a small window around it), readings of 0, NaN, inf
or outside ``[min_depth_m, max_depth_m]`` ignored. Without usable torso keypoints, the
median over the box's central region (with at least ``min_valid_pixels`` readings). The
point deprojected is the mean of the keypoints used (or the box centre) through the colour
intrinsics. Where nothing is usable the row is NaN: never a made-up position.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from edge_app.tracking.settings import PositionSettings
from edge_app.types import KEYPOINT_NAMES, Intrinsics

TORSO = tuple(KEYPOINT_NAMES.index(n) for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip"))


def _valid(values: np.ndarray, s: PositionSettings) -> np.ndarray:
    v = values[np.isfinite(values)]
    return v[(v >= s.min_depth_m) & (v <= s.max_depth_m) & (v > 0)]


def _window(depth, x, y, half):
    h, w = depth.shape
    xi, yi = int(round(x)), int(round(y))
    if not (0 <= xi < w and 0 <= yi < h):
        return depth[0:0, 0:0]
    return depth[max(0, yi - half):yi + half + 1, max(0, xi - half):xi + half + 1]


def _torso_depth(kpts, depth, scale, s: PositionSettings):
    """``(z, u, v)`` from torso keypoints, or None."""
    zs, us, vs = [], [], []
    for k in TORSO:
        x, y, conf = kpts[k]
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(conf)) or conf <= s.keypoint_conf_threshold:
            continue
        v = _valid(_window(depth, x * scale[0], y * scale[1], s.keypoint_window_px).ravel(), s)
        if v.size:
            zs.append(np.median(v))
            us.append(x)
            vs.append(y)
    if not zs:
        return None
    return float(np.median(zs)), float(np.mean(us)), float(np.mean(vs))


def _box_depth(box, depth, scale, s: PositionSettings):
    """``(z, u, v)`` from the central part of the box, or None."""
    x1, y1, x2, y2 = (float(b) for b in box)
    u, v = (x1 + x2) / 2, (y1 + y2) / 2
    hw, hh = (x2 - x1) * s.box_center_fraction / 2, (y2 - y1) * s.box_center_fraction / 2
    h, w = depth.shape
    c0 = max(0, int(np.floor((u - hw) * scale[0])))
    c1 = min(w, int(np.ceil((u + hw) * scale[0])))
    r0 = max(0, int(np.floor((v - hh) * scale[1])))
    r1 = min(h, int(np.ceil((v + hh) * scale[1])))
    if c1 <= c0 or r1 <= r0:
        return None
    vals = _valid(depth[r0:r1, c0:c1].ravel(), s)
    if vals.size < s.min_valid_pixels:
        return None
    return float(np.median(vals)), u, v


def person_xyz(boxes: np.ndarray, keypoints: Optional[np.ndarray], depth: Optional[np.ndarray],
               intrinsics: Optional[Intrinsics], settings: PositionSettings | None = None) -> np.ndarray:
    """Camera-frame ``[N, 3]`` metres (OpenCV axes) of each person; NaN rows where unknown.

    ``boxes`` are colour-image x1 y1 x2 y2, ``keypoints [N, 17, 3]`` (x, y, conf) or None,
    ``depth`` float metres aligned to the colour image (it may have another resolution:
    pixel coordinates are scaled by ``depth.shape / (intrinsics.height, intrinsics.width)``).
    """
    s = settings or PositionSettings()
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    out = np.full((len(boxes), 3), np.nan)
    if depth is None or intrinsics is None or not len(boxes):
        return out
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be a 2-D image in metres, got shape {depth.shape}")
    if keypoints is not None and np.asarray(keypoints).shape[:1] != (len(boxes),):
        raise ValueError(f"keypoints have {np.asarray(keypoints).shape[0]} rows for {len(boxes)} boxes")
    scale = (depth.shape[1] / intrinsics.width, depth.shape[0] / intrinsics.height)
    for i, box in enumerate(boxes):
        if not np.isfinite(box).all():
            continue
        found = _torso_depth(keypoints[i], depth, scale, s) if keypoints is not None else None
        if found is None:
            found = _box_depth(box, depth, scale, s)
        if found is None:
            continue
        z, u, v = found
        out[i] = ((u - intrinsics.cx) * z / intrinsics.fx, (v - intrinsics.cy) * z / intrinsics.fy, z)
    return out
