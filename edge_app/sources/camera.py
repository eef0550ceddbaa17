"""A live camera through OpenCV (``camera:N``)."""
from __future__ import annotations

import time
from typing import Optional

import cv2

from edge_app.sources.base import FrameSource, SourceError, check_image
from edge_app.sources.settings import SourceSettings
from edge_app.types import Frame


class CameraSource(FrameSource):
    """``cv2.VideoCapture(N)``; a failed read raises SourceError (the runtime reconnects)."""

    is_live = True

    def __init__(self, device: int, settings: SourceSettings):
        super().__init__()
        self.device = device
        self.name = f"camera:{device}"
        self.settings = settings
        self.cap = None
        self.open()

    def open(self) -> None:
        cap = cv2.VideoCapture(self.device)
        if not cap.isOpened():
            raise SourceError(f"{self.name}: cannot open the camera (is it connected? /dev/video{self.device})")
        s = self.settings
        if s.camera_width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, s.camera_width)
        if s.camera_height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, s.camera_height)
        if s.camera_fps:
            cap.set(cv2.CAP_PROP_FPS, s.camera_fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # we want the newest frame, not a backlog
        self.cap = cap
        fps = cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if fps and fps > 0 else None

    def read(self) -> Optional[Frame]:
        failures = 0
        while True:
            ok, bgr = self.cap.read() if self.cap is not None else (False, None)
            if not ok:
                failures += 1
                if failures >= self.settings.max_read_failures:
                    raise SourceError(f"{self.name}: {failures} failed reads in a row (camera lost)")
                time.sleep(0.01)
                continue
            why = check_image(bgr, self.name)
            if why:
                self._skip(self.delivered, why)
                continue
            now = time.monotonic()
            self.delivered += 1
            return Frame(index=self.delivered - 1, t=now - self._t0, bgr=bgr, t_capture=now)

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()
            self.cap = None
