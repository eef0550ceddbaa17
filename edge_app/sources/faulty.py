"""A fault-injecting source wrapper, for reliability tests and the soak bench.

``FaultySource(inner, faults, seed)`` passes ``inner``'s frames through and, on the
schedule of each :class:`Fault` (by read number or by period in seconds), does what a
flaky USB camera or driver does:

==================  ====================================================================
kind                what the consumer sees
==================  ====================================================================
disconnect          ``read`` raises SourceError until ``reopen`` succeeds, which it does
                    only ``duration_s`` after the disconnect (the device came back)
corrupt             the image from a random row down is random bytes (a torn transfer)
black               an all-zero image
no_image            ``bgr`` is None (a driver that returned nothing)
wrong_size          the image at half its width and height
wrong_dtype         the image as float32 in [0, 1]
gray                a 2-D (H x W) image
out_of_order        two frames swapped: the later one first, then the earlier
repeat_timestamp    the previous frame delivered again (same index and time)
depth_missing       ``depth`` is None
depth_misaligned    depth at another aspect ratio than the image
depth_nan / depth_inf / depth_zero   every depth reading NaN / +inf / 0
==================  ====================================================================

Seeded: the same faults and seed give the same frames. ``injected`` counts each kind.
"""
from __future__ import annotations

import collections
import time
from dataclasses import dataclass, replace
from typing import Callable, Optional

import cv2
import numpy as np

from edge_app.sources.base import FrameSource, SourceError
from edge_app.types import Frame, Intrinsics

FRAME_FAULTS = ("corrupt", "black", "no_image", "wrong_size", "wrong_dtype", "gray")
DEPTH_FAULTS = ("depth_missing", "depth_misaligned", "depth_nan", "depth_inf", "depth_zero")
ORDER_FAULTS = ("out_of_order", "repeat_timestamp")
FAULT_KINDS = ("disconnect",) + FRAME_FAULTS + ORDER_FAULTS + DEPTH_FAULTS


@dataclass(frozen=True)
class Fault:
    """One fault and when it strikes: at read ``at`` and/or every ``every`` reads, or at
    ``start_s`` and/or every ``every_s`` seconds of the wrapper's clock. ``count``: how many
    consecutive frames each strike affects; ``duration_s``: how long a disconnect lasts."""

    kind: str
    at: Optional[int] = None
    every: Optional[int] = None
    start_s: Optional[float] = None
    every_s: Optional[float] = None
    count: int = 1
    duration_s: float = 1.0

    def __post_init__(self):
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"fault kind {self.kind!r} is not one of {list(FAULT_KINDS)}")
        if self.at is None and self.every is None and self.start_s is None and self.every_s is None:
            raise ValueError(f"fault {self.kind!r}: give at, every, start_s or every_s")
        if (self.every is not None and self.every < 1) or (self.every_s is not None and self.every_s <= 0):
            raise ValueError(f"fault {self.kind!r}: every / every_s must be positive")
        if self.count < 1:
            raise ValueError(f"fault {self.kind!r}: count must be >= 1")


class FaultySource(FrameSource):
    """Wraps a FrameSource and injects :class:`Fault` s (see the module doc)."""

    def __init__(self, inner, faults: list, seed: int = 0, live: Optional[bool] = None,
                 base_depth_m: Optional[float] = None, clock: Callable[[], float] = time.monotonic):
        super().__init__()
        self.inner = inner
        self.faults = list(faults)
        self.rng = np.random.default_rng(seed)
        self.is_live = bool(inner.is_live) if live is None else bool(live)
        self.fps = getattr(inner, "fps", None)
        self.name = f"faulty({getattr(inner, 'name', 'source')})"
        self.base_depth_m = base_depth_m
        self.clock = clock
        self.t_start = clock()
        self.reads = 0                       # frames asked of the inner source
        self.injected: collections.Counter = collections.Counter()
        self.reopen_attempts = 0
        self._active: dict = {}              # kind -> frames left of the current strike
        self._next_s = {i: (f.start_s if f.start_s is not None else f.every_s)
                        for i, f in enumerate(self.faults)}
        self._unplugged_until: Optional[float] = None
        self._struck_at = -1
        self._held: Optional[Frame] = None   # out_of_order: the earlier frame, delivered next
        self._last: Optional[Frame] = None
        # a file served as a live camera is read at its own rate, as a camera delivers
        self._pace = 1.0 / self.fps if self.is_live and not inner.is_live and self.fps else None
        self._next_read = clock()

    # ------------------------------------------------------------------ schedule
    def _strike(self) -> None:
        n, now = self.reads, self.clock() - self.t_start
        fresh = n != self._struck_at   # a read-number schedule strikes once per read number
        self._struck_at = n
        for i, f in enumerate(self.faults):
            hit = fresh and ((f.at is not None and n == f.at) or
                             (f.every is not None and n > 0 and n % f.every == 0))
            nxt = self._next_s[i]
            if nxt is not None and now >= nxt:
                hit = True
                self._next_s[i] = nxt + f.every_s if f.every_s else None
            if hit:
                if f.kind == "disconnect":
                    if self._unplugged_until is None:
                        self._unplugged_until = self.clock() + f.duration_s
                        self.injected["disconnect"] += 1
                else:
                    self._active[f.kind] = max(self._active.get(f.kind, 0), f.count)

    def _take(self, kinds) -> Optional[str]:
        for k in kinds:
            if self._active.get(k, 0) > 0:
                self._active[k] -= 1
                self.injected[k] += 1
                return k
        return None

    # ------------------------------------------------------------------ source
    def read(self) -> Optional[Frame]:
        if self._unplugged_until is not None:
            raise SourceError(f"{self.name}: device disconnected (injected)")
        if self._held is not None:
            frame, self._held = self._held, None
            return self._deliver(frame)
        self._strike()
        if self._unplugged_until is not None:
            raise SourceError(f"{self.name}: device disconnected (injected)")
        self._wait_for_slot()
        if self._last is not None and self._take(("repeat_timestamp",)):
            return self._deliver(replace(self._last), repeat=True)
        frame = self.inner.read()
        self.reads += 1
        if frame is None:
            return None
        if self._take(("out_of_order",)):
            later = self.inner.read()
            self.reads += 1
            if later is not None:
                self._held = frame
                frame = later
        return self._deliver(frame)

    def _wait_for_slot(self) -> None:
        if self._pace is None:
            return
        self._next_read += self._pace
        delay = self._next_read - self.clock()
        if delay > 0:
            time.sleep(delay)
        else:
            self._next_read = self.clock()

    def _deliver(self, frame: Frame, repeat: bool = False) -> Frame:
        if not repeat:
            frame = self._with_depth(frame)
            self._last = frame
            kind = self._take(FRAME_FAULTS)
            if kind is not None:
                frame = replace(frame, bgr=self._damage_image(frame.bgr, kind))
            kind = self._take(DEPTH_FAULTS)
            if kind is not None:
                frame = replace(frame, depth=self._damage_depth(frame, kind))
        self.delivered += 1
        return frame

    def _with_depth(self, frame: Frame) -> Frame:
        """With ``base_depth_m``: a depth plane (1 % noise) and intrinsics if the source has none."""
        if self.base_depth_m is None or frame.depth is not None:
            return frame
        h, w = frame.bgr.shape[:2]
        depth = np.full((h, w), self.base_depth_m, np.float32)
        depth *= 1.0 + 0.01 * self.rng.standard_normal((h, w)).astype(np.float32)
        intr = frame.intrinsics or Intrinsics(float(w), float(w), w / 2.0, h / 2.0, w, h)
        return replace(frame, depth=depth, intrinsics=intr)

    def _damage_image(self, bgr: np.ndarray, kind: str):
        if kind == "no_image":
            return None
        if kind == "black":
            return np.zeros_like(bgr)
        if kind == "corrupt":
            out = bgr.copy()
            row = int(self.rng.integers(0, bgr.shape[0]))
            out[row:] = self.rng.integers(0, 256, out[row:].shape, dtype=np.uint8)
            return out
        if kind == "wrong_size":
            h, w = bgr.shape[:2]
            return cv2.resize(bgr, (max(1, w // 2), max(1, h // 2)))
        if kind == "wrong_dtype":
            return bgr.astype(np.float32) / 255.0
        if kind == "gray":
            return cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        raise AssertionError(kind)

    def _damage_depth(self, frame: Frame, kind: str):
        if kind == "depth_missing":
            return None
        h, w = (frame.depth.shape if frame.depth is not None else frame.bgr.shape[:2])
        if kind == "depth_misaligned":
            return np.full((h, max(2, w // 3)), 2.0, np.float32)   # another aspect ratio
        fill = {"depth_nan": np.nan, "depth_inf": np.inf, "depth_zero": 0.0}[kind]
        return np.full((h, w), fill, np.float32)

    def reopen(self) -> None:
        """Fails while the injected disconnect lasts, then reconnects (and reopens a live inner)."""
        self.reopen_attempts += 1
        if self._unplugged_until is not None:
            if self.clock() < self._unplugged_until:
                raise SourceError(f"{self.name}: device still disconnected (injected)")
            self._unplugged_until = None
            self._next_read = self.clock()
            if getattr(self.inner, "is_live", False):
                self.inner.reopen()

    def close(self) -> None:
        self.inner.close()

    @property
    def skipped(self) -> int:  # the inner source's unreadable frames
        return int(getattr(self.inner, "skipped", 0))

    @skipped.setter
    def skipped(self, value) -> None:  # FrameSource.__init__ sets it; the inner count wins
        pass

    def stats(self) -> dict:
        return {"reads": self.reads, "delivered": self.delivered, "injected": dict(self.injected),
                "reopen_attempts": self.reopen_attempts}
