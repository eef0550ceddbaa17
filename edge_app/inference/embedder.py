"""Re-ID CNN at run time: person crops -> L2-normalised descriptors (+ spatial feature maps).

Crops are the boxes clipped to the image, resized (stretched) to the CNN input size the
model was exported with; the graph normalises RGB 0-255 itself (see export/reid_cnn.py).
A box whose clipped crop is thinner than ``min_crop_px`` has no appearance: its rows are
NaN (unknown), as everywhere in edge_app.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from edge_app.inference.manifest import ModelError, REBUILD_HINT
from edge_app.inference.session import FallbackSession, with_threads
from edge_app.inference.settings import EmbedderSettings, InferenceSettings


class Embedder:
    """``embed(bgr, boxes, want_maps)`` on the manifest's re-ID model."""

    @property
    def info(self):
        """SessionInfo of the session in use (it changes after a run-time fallback)."""
        return self.session.info

    def __init__(self, models_dir: str | Path, embedder_settings: EmbedderSettings,
                 inference_settings: InferenceSettings, manifest: Optional[dict] = None):
        self.settings = embedder_settings
        # FallbackSession: a provider failing at run time hands over to the next one.
        self.session, _, self.entry = FallbackSession.create(
            models_dir, embedder_settings.model, with_threads(inference_settings, embedder_settings.intra_op_threads),
            manifest=manifest)
        meta = self.entry.meta
        self.height = int(meta.get("input_height", embedder_settings.input_height))
        self.width = int(meta.get("input_width", embedder_settings.input_width))
        if (self.height, self.width) != (embedder_settings.input_height, embedder_settings.input_width):
            raise ModelError(
                f"{self.entry.path}: exported for {self.height}x{self.width} crops but "
                f"embedder.input_height/input_width is {embedder_settings.input_height}x"
                f"{embedder_settings.input_width}; {REBUILD_HINT}")
        names = [o.name for o in self.session.get_outputs()]
        if "descriptor" not in names or "feature_map" not in names:
            raise ModelError(f"{self.entry.path}: outputs {names} lack 'descriptor'/'feature_map'; {REBUILD_HINT}")
        self.input_name = self.session.get_inputs()[0].name
        if not meta.get("descriptor_dim") or not meta.get("feature_map_stride"):
            raise ModelError(f"{self.entry.path}: the manifest entry lacks descriptor_dim/feature_map_stride; "
                             f"{REBUILD_HINT}")
        self.dim = int(meta["descriptor_dim"])
        self.stride = int(meta["feature_map_stride"])
        # manifests older than OSNet support: MobileNetV2's map is as wide as its descriptor
        self.channels = int(meta.get("feature_map_channels", self.dim))
        self.map_shape = (self.channels, self.height // self.stride, self.width // self.stride)
        shapes = {o.name: o.shape for o in self.session.get_outputs()}
        for out, want in (("descriptor", (self.dim,)), ("feature_map", self.map_shape)):
            got = tuple(shapes[out][1:])
            if all(isinstance(g, int) for g in got) and got != tuple(want):
                raise ModelError(f"{self.entry.path}: output {out} has shape [B, {', '.join(map(str, got))}] but "
                                 f"the manifest says [B, {', '.join(map(str, want))}]; {REBUILD_HINT}")

    def crops(self, bgr: np.ndarray, boxes: np.ndarray) -> tuple:
        """Network input ``[M, 3, H, W]`` float32 RGB 0-255 for the usable boxes, and their row indices."""
        h, w = bgr.shape[:2]
        b = np.asarray(boxes, np.float64).reshape(-1, 4)
        x1 = np.clip(np.floor(b[:, 0]), 0, w).astype(int)
        y1 = np.clip(np.floor(b[:, 1]), 0, h).astype(int)
        x2 = np.clip(np.ceil(b[:, 2]), 0, w).astype(int)
        y2 = np.clip(np.ceil(b[:, 3]), 0, h).astype(int)
        finite = np.all(np.isfinite(b), axis=1)
        ok = finite & (x2 - x1 >= self.settings.min_crop_px) & (y2 - y1 >= self.settings.min_crop_px)
        rows = np.flatnonzero(ok)
        out = np.empty((len(rows), self.height, self.width, 3), np.uint8)
        for k, i in enumerate(rows):
            out[k] = cv2.resize(bgr[y1[i]:y2[i], x1[i]:x2[i]], (self.width, self.height),
                                interpolation=cv2.INTER_LINEAR)
        # BGR HWC -> RGB CHW
        return np.ascontiguousarray(out[..., ::-1].transpose(0, 3, 1, 2), dtype=np.float32), rows

    def embed(self, bgr: np.ndarray, boxes: np.ndarray, want_maps: bool = False) -> tuple:
        """Descriptors ``[N, D]`` (L2-normalised; NaN rows for unusable boxes) and, with
        ``want_maps``, feature maps ``[N, C, h, w]`` (else None)."""
        if bgr is None or bgr.ndim != 3 or bgr.shape[2] != 3:
            raise ValueError(f"embed: expected a BGR image [H, W, 3], got shape "
                             f"{None if bgr is None else bgr.shape}")
        n = int(np.asarray(boxes).reshape(-1, 4).shape[0])
        batch, rows = self.crops(bgr, boxes)
        desc_parts, map_parts = [], []
        for s in range(0, len(rows), self.settings.max_batch):
            d, m = self.session.run(["descriptor", "feature_map"],
                                    {self.input_name: batch[s:s + self.settings.max_batch]})
            desc_parts.append(d)
            if want_maps:
                map_parts.append(m)
        desc = np.full((n, self.dim), np.nan, np.float32)
        if rows.size:
            d = np.concatenate(desc_parts)
            norm = np.linalg.norm(d, axis=1, keepdims=True)
            desc[rows] = d / np.maximum(norm, np.finfo(np.float32).tiny)
        maps = None
        if want_maps:
            maps = np.full((n,) + tuple(self.map_shape), np.nan, np.float32)
            if rows.size:
                maps[rows] = np.concatenate(map_parts)
        return desc, maps
