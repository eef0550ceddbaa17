"""A thread that reads a source continuously and keeps only its newest frame.

The main loop takes the newest frame when it is ready for one; every frame the source
delivered that the loop never took is counted as dropped (never queued up). A file source
in realtime mode is replayed at its own frame rate (``pace_fps``) so it behaves like a
camera.

A live source whose read fails is reconnected (``reconnect``: first wait, doubling up to
a bound, optionally a bounded number of attempts); meanwhile ``source_lost`` is true and
the loop reports it. Each successful reconnect bumps ``stream_generation``.

Time, waits and the thread come from the injected :class:`~edge_app.runtime.clock.Clock`
(the loop's), so the grabber runs on a test's virtual clock like the loop does.
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Optional

from edge_app.runtime.clock import REAL_CLOCK, Clock

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReconnectPolicy:
    backoff_s: float = 0.5        # wait before the first reopen
    max_backoff_s: float = 10.0   # the wait doubles up to this
    max_attempts: int = 0         # reopen attempts per loss before giving up (0 = never give up)


class LatestFrameGrabber:
    """Owns ``source.read()`` in a thread; ``take()`` hands out the newest unseen frame."""

    def __init__(self, source, pace_fps: Optional[float] = None, clock: Clock = REAL_CLOCK,
                 reconnect: Optional[ReconnectPolicy] = None):
        self.source = source
        self.reconnect = reconnect
        self.source_lost = False
        self.lost_since: Optional[float] = None
        self.lost_s_total = 0.0
        self.reconnects = 0          # successful reconnects
        self.reconnect_attempts = 0
        self.stream_generation = 0
        self.last_source_error: Optional[str] = None
        self.pace_fps = pace_fps if pace_fps and pace_fps > 0 else None
        self.clock = clock
        self._now = clock.monotonic
        self._cond = threading.Condition()
        self._ready = threading.Event()   # set while a fresh frame waits, or once the source ended
        self._latest = None
        self._fresh = False
        self.delivered = 0       # frames the source gave us
        self.taken = 0           # frames handed to the loop
        self.ended = False       # the source ended or failed
        self.error: Optional[BaseException] = None
        self._stop = threading.Event()
        self._ended = threading.Event()   # _run has returned (or is about to)
        self._thread = clock.thread(self._run, "frame-grabber")

    def start(self) -> "LatestFrameGrabber":
        self._thread.start()
        return self

    @property
    def dropped(self) -> int:
        """Frames overwritten before the loop took them (a pending one is not yet dropped)."""
        with self._cond:
            return self.delivered - self.taken - (1 if self._fresh else 0)

    def _run(self) -> None:
        period = 1.0 / self.pace_fps if self.pace_fps else None
        next_t = self._now()
        try:
            while not self._stop.is_set():
                try:
                    frame = self.source.read()
                except Exception as e:  # noqa: BLE001 - a live device that vanished: reconnect
                    if self.reconnect is None or not getattr(self.source, "is_live", False):
                        raise
                    if not self._reconnect(e):
                        break
                    next_t = self._now()
                    continue
                if frame is None:
                    break
                if not frame.t_capture:
                    frame.t_capture = self._now()
                with self._cond:
                    self._latest = frame
                    self._fresh = True
                    self.delivered += 1
                    self._ready.set()
                if period is not None:
                    # replay a file at its own rate: sleep to the next frame's slot
                    next_t += period
                    delay = next_t - self._now()
                    if delay > 0:
                        self.clock.wait(self._stop, delay)
                    else:
                        next_t = self._now()
        except Exception as e:  # noqa: BLE001 - a vanished device ends the run, reported by the loop
            self.error = e
            log.error("source %s failed: %s", getattr(self.source, "name", "?"), e)
        finally:
            with self._cond:
                self.ended = True
                self._ready.set()
            self._ended.set()

    def _reconnect(self, error: BaseException) -> bool:
        """Reopen the source with doubling back-off; False if stopped or out of attempts."""
        name = getattr(self.source, "name", "?")
        pol = self.reconnect
        self.source_lost, self.lost_since = True, self._now()
        self.last_source_error = f"{type(error).__name__}: {error}"
        log.error("source %s lost (%s); reconnecting", name, error)
        delay, attempts = pol.backoff_s, 0
        try:
            while not self.clock.wait(self._stop, delay):
                attempts += 1
                self.reconnect_attempts += 1
                try:
                    self.source.reopen()
                except Exception as e:  # noqa: BLE001 - still gone: wait longer
                    self.last_source_error = f"{type(e).__name__}: {e}"
                    if pol.max_attempts and attempts >= pol.max_attempts:
                        self.error = e
                        log.error("source %s: %d reconnect attempts failed; giving up", name, attempts)
                        return False
                    delay = min(delay * 2, pol.max_backoff_s)
                    continue
                self.reconnects += 1
                self.stream_generation += 1
                log.warning("source %s reconnected after %.1f s (%d attempts)", name,
                            self._now() - self.lost_since, attempts)
                return True
            return False
        finally:
            self.lost_s_total += self._now() - self.lost_since
            self.source_lost = False

    def take(self, timeout: float):
        """The newest frame not taken yet; None on timeout or when the source has ended
        (check ``ended``)."""
        deadline = self._now() + timeout
        while True:
            with self._cond:
                if self._fresh:
                    self._fresh = False
                    if not self.ended:
                        self._ready.clear()
                    self.taken += 1
                    return self._latest
                if self.ended:
                    return None
            remaining = deadline - self._now()
            if remaining <= 0:
                return None
            self.clock.wait(self._ready, remaining)

    def close(self, timeout: float = 2.0) -> bool:
        """Stop reading; True if the thread ended within ``timeout`` (a read blocked inside a
        driver may outlive it; the thread is a daemon)."""
        self._stop.set()
        if self._thread.is_alive():
            # through the clock: on a virtual clock the thread needs its turn to end
            if self.clock.wait(self._ended, timeout):
                self._thread.join(timeout)
        return not self._thread.is_alive()
