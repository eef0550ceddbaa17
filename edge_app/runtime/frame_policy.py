"""The two frame policies of the main loop (module doc of runtime/pipeline.py): which frame
comes next (realtime: the newest the grabber holds; ordered: the next one read), the pacing to
``rate_hz`` ticks, the warm-up and the run limits. Every wait goes through the loop's clock in
slices of ``SLICE_S``, serving control requests in between.

:class:`FramePolicy` is mixed into :class:`~edge_app.runtime.pipeline.Pipeline`.
"""
from __future__ import annotations

import logging
import threading

from edge_app.runtime.host import rss_mb

log = logging.getLogger("edge_app.runtime.pipeline")   # the loop's log, one name in the journal

SLICE_S = 0.05  # longest uninterrupted sleep: stop and control requests are seen this fast


class FramePolicy:
    """Frame selection, pacing, warm-up and limits of a :class:`~edge_app.runtime.pipeline.Pipeline`."""

    def _take_newest(self, stop: threading.Event):
        """Realtime: wait for a frame newer than the last one (serving control requests)."""
        waited_since = self.clock.monotonic()
        warned = False
        while not stop.is_set():
            frame = self.grabber.take(min(self.rt.frame_wait_s, SLICE_S))
            if frame is not None:
                return frame
            if self.grabber.ended:
                return None
            self._serve_requests()
            self._housekeeping()
            if self.grabber.source_lost:
                # the loop is healthy and the grabber is reconnecting (bounded by
                # reconnect_max_attempts): keep systemd's watchdog fed, status says source lost
                if self.watchdog is not None:
                    self.watchdog.frame_published()
                waited_since = self.clock.monotonic()
                continue
            if not warned and self.clock.monotonic() - waited_since > self.rt.stall_warn_s:
                log.warning("%s: no frame for %.1f s", getattr(self.source, "name", "source"),
                            self.clock.monotonic() - waited_since)
                warned = True
        return None

    def _sleep_until(self, t: float, stop: threading.Event) -> None:
        while not stop.is_set():
            remaining = t - self.clock.monotonic()
            if remaining <= 0:
                return
            self.clock.wait(stop, min(remaining, SLICE_S))
            self._serve_requests()

    def _limit_reached(self, warm_left: int) -> bool:
        req = self.request
        if warm_left > 0:
            return False
        return ((req.max_frames is not None and self.timing.frames >= req.max_frames)
                or (req.max_seconds is not None and self.timing.elapsed_s >= req.max_seconds))

    def _next_frame(self, stop: threading.Event):
        """The next frame to process (realtime: the newest), or None when the source ended."""
        if self.realtime:
            frame = self._take_newest(stop)
            if frame is None and self.grabber.ended and self.grabber.error is not None:
                self.source_error = str(self.grabber.error)
            return frame
        try:
            return self.source.read()
        except Exception as e:  # noqa: BLE001 - a vanished source ends the run cleanly
            self.source_error = f"{type(e).__name__}: {e}"
            log.error("%s: %s; ending the run", getattr(self.source, "name", "source"), e)
            return None

    def _count_warmup(self, warm_left: int) -> int:
        """One warm-up frame done; after the last one the figures start from zero."""
        if warm_left > 0:
            warm_left -= 1
            if warm_left == 0:
                self.timing.reset()
                self.rss_start = rss_mb()
                if self.grabber is not None:
                    self._dropped_base = self.grabber.dropped
        return warm_left

    def _pace(self, next_tick: float, period: float, stop: threading.Event) -> float:
        next_tick += period
        now = self.clock.monotonic()
        if next_tick < now:
            return now  # overran: start the next frame now, never in a burst (no idle window)
        if self.idle_gate is not None:
            self.idle_gate.open_for(next_tick - now)
        self._sleep_until(next_tick, stop)
        return next_tick
