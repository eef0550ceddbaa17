"""Annotated video: boxes, skeletons, person ids, group boxes and the target."""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from edge_app.params import ConfigError
from edge_app.runtime.outputs.base import ThreadedOutput
from edge_app.types import SKELETON, FrameResult

# BGR colours; ids cycle through a fixed palette so one person keeps one colour
PALETTE = ((230, 159, 0), (86, 180, 233), (0, 158, 115), (240, 228, 66), (0, 114, 178),
           (213, 94, 0), (204, 121, 167), (120, 120, 255))
GROUP_COLOUR = (0, 215, 255)
TARGET_COLOUR = (0, 0, 255)
KEYPOINT_MIN_CONF = 0.3  # keypoints below this confidence are not drawn (YOLO plots at 0.5)


def _colour(pid) -> tuple:
    return (200, 200, 200) if pid is None else PALETTE[int(pid) % len(PALETTE)]


def _pt(x, y) -> tuple:
    return int(round(x)), int(round(y))


def draw(frame_bgr: np.ndarray, result) -> np.ndarray:
    """A copy of ``frame_bgr`` with ``result`` (FrameResult or its to_json dict) drawn on it."""
    rec = result.to_json() if isinstance(result, FrameResult) else result
    img = frame_bgr.copy()
    scale = max(img.shape[:2]) / 640.0
    thick = max(1, int(round(2 * scale)))
    font = 0.5 * scale
    for g in rec.get("groups", []):
        x1, y1, x2, y2 = g["box"]
        cv2.rectangle(img, _pt(x1, y1), _pt(x2, y2), GROUP_COLOUR, thick + 1)
        cv2.putText(img, f"G{g['id']}", _pt(x1, y2 + 16 * scale), cv2.FONT_HERSHEY_SIMPLEX,
                    font, GROUP_COLOUR, thick)
    target = rec.get("target") or {}
    target_id = target.get("id")
    for p in rec.get("persons", []):
        pid = p.get("id")
        colour = _colour(pid)
        x1, y1, x2, y2 = p["box"]
        is_target = target_id is not None and pid == target_id
        cv2.rectangle(img, _pt(x1, y1), _pt(x2, y2), TARGET_COLOUR if is_target else colour,
                      thick * (3 if is_target else 1))
        kpts = p.get("keypoints")
        if kpts:
            for a, b in SKELETON:
                if kpts[a][2] >= KEYPOINT_MIN_CONF and kpts[b][2] >= KEYPOINT_MIN_CONF:
                    cv2.line(img, _pt(*kpts[a][:2]), _pt(*kpts[b][:2]), colour, thick)
            for x, y, c in kpts:
                if c >= KEYPOINT_MIN_CONF:
                    cv2.circle(img, _pt(x, y), thick + 1, colour, -1)
        label = "" if pid is None else f"{pid}"
        if p.get("group") is not None:
            label += f" G{p['group']}"
        if is_target:
            label += f" TARGET {target.get('state', '')}"
        if label:
            cv2.putText(img, label.strip(), _pt(x1, y1 - 4 * scale), cv2.FONT_HERSHEY_SIMPLEX,
                        font, TARGET_COLOUR if is_target else colour, thick)
    if rec.get("crowded"):
        cv2.putText(img, "CROWDED", _pt(8 * scale, 24 * scale), cv2.FONT_HERSHEY_SIMPLEX,
                    font * 1.5, (0, 0, 255), thick)
    return img


# codec name -> (OpenCV FourCC, file suffix)
CODECS = {"vp9": ("VP90", ".webm"), "vp8": ("VP80", ".webm"), "mp4v": ("mp4v", ".mp4"), "mjpg": ("MJPG", ".avi")}


def video_path(out_dir: str | Path, codec: str, stem: str = "annotated") -> Path:
    return Path(out_dir) / f"{stem}{CODECS[codec][1]}"


def check_codec(codec: str, where: Path) -> None:
    """ConfigError when this OpenCV cannot write ``codec`` (checked on a tiny file in ``where``)."""
    fourcc, suffix = CODECS[codec]
    probe = Path(where) / f".codec-probe{suffix}"
    w = cv2.VideoWriter(str(probe), cv2.VideoWriter_fourcc(*fourcc), 5.0, (64, 64))
    ok = w.isOpened()
    w.release()
    probe.unlink(missing_ok=True)
    if not ok:
        raise ConfigError(f"outputs.video_codec: this OpenCV ({cv2.__version__}) cannot write {codec} "
                          f"({fourcc} in {suffix}); set outputs.video_codec to one of "
                          f"{[c for c in CODECS if c != codec]}")


class VideoOutput(ThreadedOutput):
    """Writes the annotated video (``annotated.webm`` for vp9/vp8); the writer opens on the
    first frame (its size). The codec is checked when the output opens."""

    name = "video"
    wants_image = True

    def __init__(self, path: str | Path, fps: float, codec: str = "vp8", queue_size: int = 64,
                 scale: float = 1.0):
        self.path = Path(path)
        self.scale = float(scale)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps = float(fps)
        self.codec = codec
        self.fourcc = CODECS[codec][0]
        check_codec(codec, self.path.parent)
        self._writer = None
        self._size = None
        self._write_s = 0.0
        super().__init__(queue_size, 0.0)

    # libvpx holds up to 25 frames of look-ahead: releasing the writer encodes them
    LOOKAHEAD_FRAMES = 25
    CLOSE_GRACE_S = 60.0   # returns as soon as the file is done; a loaded 2-core box needed > 5 s

    def close(self, timeout: float = 5.0) -> bool:
        """As for any output, plus the time the queued and the encoder's look-ahead frames take
        at the measured encoding speed: a closed file is a whole WebM, never a cut one."""
        per_frame = self._write_s / self.written if self.written else 0.0
        backlog = self.lag + min(self.written, self.LOOKAHEAD_FRAMES)
        # the first writes only fill the look-ahead (fast): at least CLOSE_GRACE_S more
        return super().close(timeout + max(self.CLOSE_GRACE_S, 2.0 * per_frame * backlog))

    def _write(self, record: dict, image) -> None:
        if image is None:
            return
        if self._writer is None:
            h, w = image.shape[:2]
            # even sizes: the VP8/VP9 encoders want 4:2:0 chroma
            self._size = (max(2, 2 * round(w * self.scale / 2)), max(2, 2 * round(h * self.scale / 2)))
            self._full = (w, h)
            self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*self.fourcc),
                                           self.fps, self._size)
            if not self._writer.isOpened():
                self._writer = None
                raise RuntimeError(f"{self.path}: OpenCV cannot open a {self.codec} video writer")
        if (image.shape[1], image.shape[0]) != self._full:
            image = cv2.resize(image, self._full)
        t0 = time.perf_counter()
        shown = draw(image, record)
        if self._size != self._full:
            shown = cv2.resize(shown, self._size, interpolation=cv2.INTER_AREA)
        self._writer.write(shown)
        self._write_s += time.perf_counter() - t0

    def _close(self) -> None:
        if self._writer is not None:
            self._writer.release()
