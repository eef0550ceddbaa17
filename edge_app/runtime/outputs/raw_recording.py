"""``run --record PATH``: the raw frames (colour, depth, intrinsics) into an MCAP
recording through the sources' FrameRecorder, off the main loop's thread."""
from __future__ import annotations

from edge_app.runtime.outputs.base import ThreadedOutput


class RawFrameRecording(ThreadedOutput):
    """Queues each Frame (passed as the ``image`` argument) to ``FrameRecorder.write``."""

    name = "record"
    wants_image = True
    wants_frame = True  # the pipeline passes the whole Frame, not just its BGR image

    def __init__(self, path: str, queue_size: int = 64, flush_every_s: float = 1.0, retry_s: float = 10.0):
        from edge_app.sources.recording import FrameRecorder

        self.path = path
        self._rec = FrameRecorder(path, retry_s=retry_s)
        super().__init__(queue_size, flush_every_s)

    def _flush(self) -> None:
        self._rec.flush()   # the chunk in progress: a crash loses at most flush_every_s

    def _write(self, record: dict, frame) -> None:
        if frame is not None:
            self._rec.write(frame)

    def _close(self) -> None:
        self._rec.close()

    def stats(self) -> dict:
        return dict(super().stats(), **self._rec.stats())
