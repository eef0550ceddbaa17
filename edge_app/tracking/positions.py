"""Each person's camera-frame position (x, y, z) from a depth image and pose keypoints.

Depth: the median of the torso keypoints' depths (shoulders and hips above a confidence;
each keypoint's depth is the median of a small window around it), readings of 0, NaN, inf
or outside ``[min_depth_m, max_depth_m]`` ignored. Without usable torso keypoints, the
median over the box's central region (with at least ``min_valid_pixels`` readings). The
point deprojected is the mean of the confident torso keypoints inside the image (or the box
centre) through the colour intrinsics. Where nothing is usable the row is NaN: never a made-up position.

Occlusion: where two boxes overlap, the overlap's pixels belong to the nearer person, so a
partly hidden person must not read its occluder's depth. Each person is first measured on
the pixels no other box covers (its exclusive depth; where it has none, on all its pixels);
a box whose person is nearer by that measure is an occluder, and the person's depth is
then measured with its occluders' pixels left out (NaN when nothing else is left). The
nearest person of an overlap keeps every pixel of its box. Two at the same depth read the
same surface: duplicate detections of one person, or a hidden person whose every own pixel
reads its occluder. The overlap then goes to the one measured on its own pixels, then to
the more confident detection (``scores``), and the other is left without it; a tie on all
three hides the overlap from both. (Real depth noise breaks such ties at random; rendered
depth, flat per person, makes them exact: duplicates would otherwise lose every pixel.)
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from edge_app.tracking.settings import PositionSettings
from edge_app.types import KEYPOINT_NAMES, Intrinsics

TORSO = tuple(KEYPOINT_NAMES.index(n) for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip"))
NO_BLOCKERS = np.zeros((0, 4))


def _valid(values: np.ndarray, s: PositionSettings) -> np.ndarray:
    v = values[np.isfinite(values)]
    return v[(v >= s.min_depth_m) & (v <= s.max_depth_m) & (v > 0)]


def _region(depth, r0, r1, c0, c1, blockers, s: PositionSettings) -> np.ndarray:
    """Valid depths of ``depth[r0:r1, c0:c1]`` outside every ``blockers`` box (depth pixels,
    x1 y1 x2 y2; a pixel is covered when its centre is inside)."""
    h, w = depth.shape
    r0, r1, c0, c1 = max(0, r0), min(h, r1), max(0, c0), min(w, c1)
    if r1 <= r0 or c1 <= c0:
        return depth[0:0, 0:0].ravel()
    patch = depth[r0:r1, c0:c1]
    if len(blockers):
        ys = np.arange(r0, r1) + 0.5
        xs = np.arange(c0, c1) + 0.5
        in_y = (ys[None, :] >= blockers[:, 1:2]) & (ys[None, :] < blockers[:, 3:4])   # [B, rows]
        in_x = (xs[None, :] >= blockers[:, 0:1]) & (xs[None, :] < blockers[:, 2:3])   # [B, cols]
        covered = np.einsum("br,bc->rc", in_y.astype(np.uint8), in_x.astype(np.uint8)) > 0
        patch = patch[~covered]
    return _valid(patch.ravel(), s)


def _torso_depth(kpts, depth, scale, blockers, s: PositionSettings):
    """``(z, u, v)`` from torso keypoints, or None."""
    zs, us, vs = [], [], []
    half = s.keypoint_window_px
    for k in TORSO:
        x, y, conf = kpts[k]
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(conf)) or conf <= s.keypoint_conf_threshold:
            continue
        xi, yi = int(round(x * scale[0])), int(round(y * scale[1]))
        if not (0 <= xi < depth.shape[1] and 0 <= yi < depth.shape[0]):
            continue
        # The keypoint is the pose model's estimate of the joint even where its pixels read
        # nothing or belong to an occluder: it places the person; only readings give depth.
        us.append(x)
        vs.append(y)
        v = _region(depth, yi - half, yi + half + 1, xi - half, xi + half + 1, blockers, s)
        if v.size:
            zs.append(np.median(v))
    if not zs:
        return None
    return float(np.median(zs)), float(np.mean(us)), float(np.mean(vs))


def _box_depth(box, depth, scale, blockers, s: PositionSettings):
    """``(z, u, v)`` from the central part of the box, or None."""
    x1, y1, x2, y2 = (float(b) for b in box)
    u, v = (x1 + x2) / 2, (y1 + y2) / 2
    hw, hh = (x2 - x1) * s.box_center_fraction / 2, (y2 - y1) * s.box_center_fraction / 2
    vals = _region(depth, int(np.floor((v - hh) * scale[1])), int(np.ceil((v + hh) * scale[1])),
                   int(np.floor((u - hw) * scale[0])), int(np.ceil((u + hw) * scale[0])), blockers, s)
    if vals.size < s.min_valid_pixels:
        return None
    return float(np.median(vals)), u, v


def _measure(i, boxes, keypoints, depth, scale, blockers, s):
    found = _torso_depth(keypoints[i], depth, scale, blockers, s) if keypoints is not None else None
    return found if found is not None else _box_depth(boxes[i], depth, scale, blockers, s)


def _overlaps(boxes: np.ndarray) -> np.ndarray:
    """``[N, N]`` bool: boxes i and j (i != j) share some area."""
    ix = np.minimum(boxes[:, None, 2], boxes[None, :, 2]) - np.maximum(boxes[:, None, 0], boxes[None, :, 0])
    iy = np.minimum(boxes[:, None, 3], boxes[None, :, 3]) - np.maximum(boxes[:, None, 1], boxes[None, :, 1])
    out = (ix > 0) & (iy > 0)
    np.fill_diagonal(out, False)
    return out


def person_xyz(boxes: np.ndarray, keypoints: Optional[np.ndarray], depth: Optional[np.ndarray],
               intrinsics: Optional[Intrinsics], settings: PositionSettings | None = None,
               scores: Optional[np.ndarray] = None) -> np.ndarray:
    """Camera-frame ``[N, 3]`` metres (OpenCV axes) of each person; NaN rows where unknown.

    ``boxes`` are colour-image x1 y1 x2 y2 of every person in the frame (the others' boxes
    decide who hides whom: see the module doc), ``keypoints [N, 17, 3]`` (x, y, conf) or None,
    ``depth`` float metres aligned to the colour image (it may have another resolution:
    pixel coordinates are scaled by ``depth.shape / (intrinsics.height, intrinsics.width)``),
    ``scores [N]`` the detection confidences (they settle ties of depth; None: no tie is settled).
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
    ok = np.isfinite(boxes).all(axis=1)
    in_depth = boxes * np.array([scale[0], scale[1], scale[0], scale[1]])
    overlap = _overlaps(np.where(ok[:, None], boxes, 0.0)) & ok[:, None] & ok[None, :]
    # Pass 1: who is nearer, from each person's own (unshared) pixels.
    ref = np.full(len(boxes), np.nan)
    own = np.zeros(len(boxes), dtype=bool)      # ref read on the person's own pixels
    for i in np.flatnonzero(overlap.any(axis=1)):
        found = _measure(i, boxes, keypoints, depth, scale, in_depth[overlap[i]], s)
        own[i] = found is not None
        found = found or _measure(i, boxes, keypoints, depth, scale, NO_BLOCKERS, s)
        if found is not None:
            ref[i] = found[0]
    conf = np.zeros(len(boxes)) if scores is None else np.asarray(scores, dtype=np.float64).reshape(-1)
    if conf.shape != (len(boxes),):
        raise ValueError(f"scores have {conf.size} values for {len(boxes)} boxes")
    # Pass 2: each person measured without the pixels of the boxes in front of it.
    for i in np.flatnonzero(ok):
        # NaN compares false: a person of unknown depth occludes no one.
        tie_lost = (ref == ref[i]) & ((own > own[i]) | ((own == own[i]) & (conf >= conf[i])))
        occluders = overlap[i] & ((ref < ref[i]) | tie_lost)
        found = _measure(i, boxes, keypoints, depth, scale, in_depth[occluders], s)
        if found is None:
            continue
        z, u, v = found
        out[i] = ((u - intrinsics.cx) * z / intrinsics.fx, (v - intrinsics.cy) * z / intrinsics.fy, z)
    return out
