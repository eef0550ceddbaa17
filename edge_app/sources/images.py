"""A folder of images, optionally with aligned 16-bit depth PNGs and an intrinsics YAML."""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Optional

import cv2
import numpy as np
import yaml

from edge_app.sources.base import FrameSource, SourceError, check_image, depth_to_metres
from edge_app.sources.settings import SourceSettings
from edge_app.types import Frame, Intrinsics

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}


def load_intrinsics(path: str | Path) -> Intrinsics:
    """An intrinsics YAML with fx, fy, cx, cy, width, height."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise SourceError(f"{p}: cannot read intrinsics ({e})") from None
    if not isinstance(data, dict):
        raise SourceError(f"{p}: intrinsics must be a mapping with fx, fy, cx, cy, width, height")
    missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in data]
    if missing:
        raise SourceError(f"{p}: intrinsics lack {', '.join(missing)}")
    try:
        k = Intrinsics.from_dict(data)
    except (TypeError, ValueError) as e:
        raise SourceError(f"{p}: bad intrinsics value ({e})") from None
    if not (k.fx > 0 and k.fy > 0 and k.width > 0 and k.height > 0):
        raise SourceError(f"{p}: fx, fy, width and height must be positive")
    return k


class ImageFolderSource(FrameSource):
    """Images in name order; depth ``<depth_dir>/<same stem>.png`` (uint16) when configured."""

    def __init__(self, folder: str, settings: SourceSettings):
        super().__init__()
        self.folder = Path(folder)
        self.name = str(self.folder)
        self.settings = settings
        if not self.folder.is_dir():
            raise SourceError(f"{self.folder}: no such image folder")
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise SourceError(f"{self.folder}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        self.depth_dir = Path(settings.depth_dir) if settings.depth_dir else None
        if self.depth_dir is not None and not self.depth_dir.is_dir():
            raise SourceError(f"{self.depth_dir}: no such depth folder (source.depth_dir)")
        self.intrinsics = load_intrinsics(settings.intrinsics) if settings.intrinsics else None
        self.fps = settings.camera_fps or None
        self._pos = 0
        self.depth_problems = 0

    def _depth_for(self, img: Path, shape) -> tuple:
        p = self.depth_dir / (img.stem + ".png")
        if not p.exists():
            return None, f"no depth image {p.name}"
        raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
            return None, f"{p.name}: not a single-channel 16-bit PNG"
        if raw.shape != shape:
            return None, f"{p.name}: depth {raw.shape} not aligned with colour {shape}"
        return depth_to_metres(raw, self.settings.depth_scale), None

    def read(self) -> Optional[Frame]:
        while self._pos < len(self.files) or (self.settings.loop and self.delivered):
            if self._pos >= len(self.files):
                self._pos = 0
            path = self.files[self._pos]
            index = self._pos
            self._pos += 1
            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
            why = check_image(bgr, str(path))
            if why:
                self._skip(index, f"{path.name}: {why}")
                continue
            depth = None
            if self.depth_dir is not None:
                depth, problem = self._depth_for(path, bgr.shape[:2])
                if problem:
                    # Colour is still usable: the frame goes on without depth (2-D association).
                    self._warn_depth(index, problem)
            t = index / self.fps if self.fps else float(index)
            self.delivered += 1
            return Frame(index=self.delivered - 1, t=float(t), bgr=bgr, depth=depth,
                         intrinsics=self.intrinsics, t_capture=time.monotonic())
        return None

    def _warn_depth(self, index: int, why: str) -> None:
        self.depth_problems += 1
        if self.depth_problems <= 10:
            log.warning("%s: frame %d has no usable depth: %s", self.name, index, why)
