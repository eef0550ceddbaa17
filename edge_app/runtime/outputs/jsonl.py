"""``frames.jsonl``: one JSON object per frame (FrameResult.to_json), flushed periodically."""
from __future__ import annotations

import json
import os
from pathlib import Path

from edge_app.runtime.outputs.base import ThreadedOutput


class JsonlOutput(ThreadedOutput):
    """Appends one line per record; rotates to ``<name>.1`` past ``max_bytes`` (0 = never)."""

    name = "jsonl"
    wants_image = False

    def __init__(self, path: str | Path, queue_size: int = 64, flush_every_s: float = 1.0,
                 max_bytes: int = 0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.max_bytes = int(max_bytes)
        self._fh = open(self.path, "w", encoding="utf-8")
        self.rotations = 0
        super().__init__(queue_size, flush_every_s)

    def _write(self, record: dict, image) -> None:
        # allow_nan=False: a NaN would make the line unreadable to strict JSON parsers
        self._fh.write(json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n")
        if self.max_bytes and self._fh.tell() >= self.max_bytes:
            self._rotate()

    def _rotate(self) -> None:
        self._fh.close()
        os.replace(self.path, self.path.with_name(self.path.name + ".1"))
        self._fh = open(self.path, "w", encoding="utf-8")
        self.rotations += 1

    def _flush(self) -> None:
        self._fh.flush()

    def _close(self) -> None:
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._fh.close()
