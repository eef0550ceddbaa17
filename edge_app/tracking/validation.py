"""Checks on the detections a tracker is given: reject (library) or drop (service)."""
from __future__ import annotations

import numpy as np

from edge_app.types import Detections


class InvalidDetectionsError(ValueError):
    """Detections a tracker cannot use; the message names the frame and the rows."""


def invalid_rows(det: Detections, min_box_px: float) -> np.ndarray:
    """Boolean mask of rows whose box or score is NaN/inf, whose box is thinner than
    ``min_box_px`` (zero or negative width/height), or whose embedding is not finite (the
    embedder's NaN row for a box with no pixels in the image)."""
    b = np.asarray(det.boxes, dtype=np.float64)
    s = np.asarray(det.scores, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(b).all(axis=1) | ~np.isfinite(s)
        bad |= ~((b[:, 2] - b[:, 0]) >= min_box_px) | ~((b[:, 3] - b[:, 1]) >= min_box_px)
        if det.embeddings is not None and det.embeddings.ndim == 2:
            bad |= ~np.isfinite(det.embeddings).all(axis=1)
    return bad


def _check_shapes(det: Detections):
    n = det.boxes.shape[0] if det.boxes.ndim == 2 else -1
    where = f"frame {det.frame_index}"
    if det.boxes.ndim != 2 or det.boxes.shape[1] != 4:
        raise InvalidDetectionsError(f"{where}: boxes must be [N, 4], got {det.boxes.shape}")
    if det.scores.shape != (n,):
        raise InvalidDetectionsError(f"{where}: scores must be [{n}], got {det.scores.shape}")
    for name in ("keypoints", "xyz", "embeddings"):
        a = getattr(det, name)
        if a is not None and a.shape[0] != n:
            raise InvalidDetectionsError(f"{where}: {name} has {a.shape[0]} rows for {n} boxes")
    if det.xyz is not None and det.xyz.shape[1:] != (3,):
        raise InvalidDetectionsError(f"{where}: xyz must be [N, 3], got {det.xyz.shape}")
    if det.embeddings is not None and det.embeddings.ndim != 2:
        raise InvalidDetectionsError(f"{where}: embeddings must be an [N, D] array, got {det.embeddings.shape}")


def validate_detections(det: Detections, min_box_px: float) -> None:
    """Raise :class:`InvalidDetectionsError` naming the frame if any row is unusable."""
    _check_shapes(det)
    bad = invalid_rows(det, min_box_px)
    if bad.any():
        rows = np.flatnonzero(bad)
        first = rows[0]
        raise InvalidDetectionsError(
            f"frame {det.frame_index}: detection(s) {rows.tolist()} have a NaN/infinite score, "
            f"box or embedding, or a box under {min_box_px} px wide/high (first: box "
            f"{np.asarray(det.boxes[first]).tolist()}, score {float(det.scores[first])})")


def sanitize_detections(det: Detections, min_box_px: float = 1e-3) -> tuple[Detections, int]:
    """The service path: drop unusable rows instead of raising; returns ``(kept, n_dropped)``."""
    _check_shapes(det)
    bad = invalid_rows(det, min_box_px)
    if not bad.any():
        return det, 0
    return det.subset(~bad), int(bad.sum())
