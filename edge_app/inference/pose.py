"""YOLO11-pose person detector on ONNX Runtime: letterbox, decode ``[1, 56, N]``, NMS.

Output rows of the exported head: 0-3 box centre x, y, width, height (letterboxed input
pixels); 4 person score (already sigmoid); 5-55 seventeen (x, y, conf) keypoints.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from edge_app.inference.band_placement import AutoBand
from edge_app.inference.manifest import ModelError
from edge_app.inference.session import FallbackSession, with_threads
from edge_app.inference.settings import BandSettings, DetectorSettings, InferenceSettings
from edge_app.types import NUM_KEYPOINTS, Detections

PAD_VALUE = 114  # Ultralytics' letterbox grey; the model was trained with it


@dataclass(frozen=True)
class Letterbox:
    """How an image was resized and padded into the square network input."""

    scale: float
    pad_x: float
    pad_y: float
    width: int   # original image size
    height: int

    def to_original(self, xy: np.ndarray) -> np.ndarray:
        """Network-input pixel coordinates (..., 2) -> original image coordinates."""
        out = np.empty_like(xy, dtype=np.float32)
        out[..., 0] = (xy[..., 0] - self.pad_x) / self.scale
        out[..., 1] = (xy[..., 1] - self.pad_y) / self.scale
        return out

    def to_input(self, xy: np.ndarray) -> np.ndarray:
        out = np.empty_like(xy, dtype=np.float32)
        out[..., 0] = xy[..., 0] * self.scale + self.pad_x
        out[..., 1] = xy[..., 1] * self.scale + self.pad_y
        return out


def letterbox(bgr: np.ndarray, size, margin: int = 0) -> tuple:
    """Resize keeping aspect ratio and pad to ``size`` (an int: square; or ``(width, height)``),
    leaving at least ``margin`` pixels of padding on every side; returns (NCHW float32 RGB, Letterbox)."""
    if bgr is None or bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
        shape = None if bgr is None else (bgr.shape, bgr.dtype)
        raise ValueError(f"expected an HxWx3 uint8 BGR image, got {shape}")
    out_w, out_h = (size, size) if isinstance(size, (int, np.integer)) else (int(size[0]), int(size[1]))
    h, w = bgr.shape[:2]
    scale = min((out_h - 2 * margin) / h, (out_w - 2 * margin) / w)
    nw, nh = int(round(w * scale)), int(round(h * scale))
    pad_x, pad_y = (out_w - nw) / 2.0, (out_h - nh) / 2.0
    left, top = int(round(pad_x - 0.1)), int(round(pad_y - 0.1))
    resized = cv2.resize(bgr, (nw, nh), interpolation=cv2.INTER_LINEAR) if (nw, nh) != (w, h) else bgr
    canvas = np.full((out_h, out_w, 3), PAD_VALUE, np.uint8)
    canvas[top:top + nh, left:left + nw] = resized
    blob = cv2.dnn.blobFromImage(canvas, 1.0 / 255.0, swapRB=True)  # NCHW float32 RGB
    return blob, Letterbox(scale, float(left), float(top), w, h)


@dataclass
class Candidates:
    """One pass's persons after its own NMS, in original image coordinates."""

    boxes: np.ndarray    # [N, 4] x1 y1 x2 y2
    scores: np.ndarray   # [N]
    kpts: np.ndarray     # [N, 17, 3]

    @staticmethod
    def empty() -> "Candidates":
        return Candidates(np.zeros((0, 4), np.float32), np.zeros(0, np.float32),
                          np.zeros((0, NUM_KEYPOINTS, 3), np.float32))

    def take(self, keep: np.ndarray) -> "Candidates":
        return Candidates(self.boxes[keep], self.scores[keep], self.kpts[keep])

    def shifted(self, dy: float) -> "Candidates":
        boxes, kpts = self.boxes.copy(), self.kpts.copy()
        boxes[:, [1, 3]] += dy
        kpts[..., 1] += dy
        return Candidates(boxes, self.scores, kpts)


def nms(boxes: np.ndarray, scores: np.ndarray, score_threshold: float, iou: float, top_k: int) -> np.ndarray:
    """OpenCV's NMS on x1 y1 x2 y2 boxes; indices kept, best score first."""
    if len(boxes) == 0:
        return np.zeros(0, np.int64)
    xywh = np.column_stack([boxes[:, 0], boxes[:, 1], boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]])
    idx = np.asarray(cv2.dnn.NMSBoxes(xywh.tolist(), scores.tolist(), score_threshold, iou, top_k=top_k),
                     dtype=np.int64).reshape(-1)
    return idx[np.argsort(-scores[idx], kind="stable")][:top_k]


def merge_passes(parts: list, iou: float, top_k: int) -> Candidates:
    """Persons of several passes: one person found by two passes is kept once (OpenCV NMS)."""
    if len(parts) == 1:
        return parts[0]
    both = Candidates(np.concatenate([p.boxes for p in parts]), np.concatenate([p.scores for p in parts]),
                      np.concatenate([p.kpts for p in parts]))
    return both.take(nms(both.boxes, both.scores, 0.0, iou, top_k))


class PoseDecoder:
    """Turns the raw head output into Detections in original image coordinates."""

    def __init__(self, settings: DetectorSettings):
        self.settings = settings

    def run(self, session, bgr: np.ndarray, frame_index: int = -1, size=None) -> Detections:
        """Letterbox, run ``session``, decode (used by the export step's parity checks too)."""
        blob, lb = letterbox(bgr, self.settings.imgsz if size is None else size)
        raw = session.run(None, {session.get_inputs()[0].name: blob})[0]
        return self.decode(raw, lb, frame_index)

    def candidates(self, raw: np.ndarray, lb: Letterbox) -> Candidates:
        """Persons above the score threshold after NMS, boxes clipped to the image."""
        s = self.settings
        if raw.ndim != 3 or raw.shape[0] != 1 or raw.shape[1] != 5 + 3 * NUM_KEYPOINTS:
            raise ValueError(f"pose output has shape {raw.shape}, expected [1, 56, N]")
        pred = raw[0].T  # [N, 56]
        pred = pred[pred[:, 4] >= s.conf_threshold]
        if len(pred) == 0:
            return Candidates.empty()
        c = pred[:, :4]
        corners = np.column_stack([c[:, 0] - c[:, 2] / 2, c[:, 1] - c[:, 3] / 2,
                                   c[:, 0] + c[:, 2] / 2, c[:, 1] + c[:, 3] / 2])
        scores = pred[:, 4]
        idx = nms(corners, scores, s.conf_threshold, s.iou_threshold, s.max_detections)
        if len(idx) == 0:
            return Candidates.empty()
        boxes = lb.to_original(corners[idx].reshape(-1, 2, 2)).reshape(-1, 4)
        boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0, lb.width)
        boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0, lb.height)
        kpts = pred[idx, 5:].reshape(-1, NUM_KEYPOINTS, 3).astype(np.float32)
        kpts[..., :2] = lb.to_original(kpts[..., :2])
        return Candidates(boxes.astype(np.float32), scores[idx].astype(np.float32), kpts)

    def finish(self, c: Candidates, frame_index: int = -1) -> Detections:
        s = self.settings
        big = ((c.boxes[:, 2] - c.boxes[:, 0]) >= s.min_box_px) & ((c.boxes[:, 3] - c.boxes[:, 1]) >= s.min_box_px)
        if not big.any():
            return Detections.empty(frame_index)
        return Detections(c.boxes[big], c.scores[big], c.kpts[big], None, None, frame_index)

    def decode(self, raw: np.ndarray, lb: Letterbox, frame_index: int = -1) -> Detections:
        return self.finish(self.candidates(raw, lb), frame_index)


def band_rows(height: int, band: BandSettings) -> tuple:
    """The band's first and last+1 pixel rows in a frame of ``height`` rows."""
    y0 = int(np.floor(band.top * height))
    y1 = max(int(np.ceil(band.bottom * height)), y0 + 1)
    return y0, min(y1, height)


def band_candidates(decoder: PoseDecoder, run, bgr: np.ndarray, band: BandSettings) -> Candidates:
    """Second pass: the band's rows letterboxed into the band graph (``run(blob) -> raw``);
    boxes touching a band edge that lies inside the frame (a person cut by it) are dropped."""
    y0, y1 = band_rows(bgr.shape[0], band)
    blob, lb = letterbox(np.ascontiguousarray(bgr[y0:y1]), (band.width, band.height), band.margin_px)
    c = decoder.candidates(run(blob), lb)
    cut_top = (c.boxes[:, 1] <= band.edge_px) if y0 > 0 else np.zeros(len(c.scores), bool)
    cut_bottom = (c.boxes[:, 3] >= (y1 - y0) - band.edge_px) if y1 < bgr.shape[0] else np.zeros(len(c.scores), bool)
    return c.take(~(cut_top | cut_bottom)).shifted(float(y0))


def band_model_name(model: str, band: BandSettings) -> str:
    """Manifest name of the band graph (its own fixed input size)."""
    return f"{model}-band{band.width}x{band.height}"


class PoseDetector:
    """The configured pose model on the best available provider (and its band pass, if on)."""

    def __init__(self, models_dir: str | Path, settings: DetectorSettings, inference: InferenceSettings):
        self.settings = settings
        self.decoder = PoseDecoder(settings)
        precision_for = {"cpu": settings.cpu_precision}
        inference = with_threads(inference, settings.intra_op_threads)
        # a provider that fails at run time hands over to the next one (session.py)
        self.session, _, self.entry = FallbackSession.create(models_dir, settings.model, inference,
                                                             precision_for=precision_for)
        model_size = self.entry.meta.get("imgsz")
        if model_size is not None and int(model_size) != settings.imgsz:
            raise ModelError(
                f"{self.entry.path}: exported at imgsz {model_size} but detector.imgsz is "
                f"{settings.imgsz}; re-export with `edge-app export` after changing the config")
        self.input_name = self.session.get_inputs()[0].name
        self.band_session = None
        # placement auto: the band follows this camera's own people (inference/band_placement.py)
        self.auto_band = AutoBand(settings.band) if settings.band.enabled and settings.band.placement == "auto" else None
        if settings.band.enabled:
            self.band_session, _, _ = FallbackSession.create(
                models_dir, band_model_name(settings.model, settings.band), inference, precision_for=precision_for)

    @property
    def info(self):
        """The current session's SessionInfo (it changes after a run-time provider fallback)."""
        return self.session.info

    def preprocess(self, bgr: np.ndarray) -> tuple:
        return letterbox(bgr, self.settings.imgsz)

    def infer(self, blob: np.ndarray) -> np.ndarray:
        return self.session.run(None, {self.input_name: blob})[0]

    def infer_band(self, blob: np.ndarray) -> np.ndarray:
        return self.band_session.run(None, {self.band_session.get_inputs()[0].name: blob})[0]

    def detect(self, bgr: np.ndarray, frame_index: int = -1) -> Detections:
        blob, lb = self.preprocess(bgr)
        full = self.decoder.candidates(self.infer(blob), lb)
        band_settings = self.settings.band
        if self.auto_band is not None:
            self.auto_band.observe(full.boxes, full.scores, lb.width, lb.height, lb.scale)
            band_settings = self.auto_band.band()
        if self.band_session is None or band_settings is None:
            return self.decoder.finish(full, frame_index)
        band = band_candidates(self.decoder, self.infer_band, bgr, band_settings)
        merged = merge_passes([full, band], self.settings.band.merge_iou, self.settings.max_detections)
        return self.decoder.finish(merged, frame_index)
