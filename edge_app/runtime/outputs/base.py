"""An output behind a bounded queue and its own thread.

``submit`` does not block by default: when the queue is full (a slow disk, a stuck
consumer) the item is dropped and counted, so the main loop keeps its rate. Offline
(files read in order) the pipeline lets it wait a bounded time instead, so no line is lost. ``close`` drains what is queued,
then closes the sink, waiting at most ``timeout`` seconds.
"""
from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Optional

log = logging.getLogger(__name__)

_STOP = object()


class ThreadedOutput:
    """Subclasses implement ``_write(record, image)`` and ``_close()``; ``_flush()`` is optional.
    They open their sink first and call ``super().__init__`` last (it starts the thread)."""

    name = "output"

    def __init__(self, queue_size: int = 64, flush_every_s: float = 0.0):
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self.flush_every_s = flush_every_s
        self.written = 0
        self.dropped = 0
        self.errors = 0
        self.last_error: Optional[str] = None
        self.write_ms_max = 0.0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"out-{self.name}", daemon=True)
        self._thread.start()

    def submit(self, record: dict, image=None, wait_s: float = 0.0) -> bool:
        """Queue one frame's record (and its BGR image when the output wants one).

        ``wait_s`` > 0 waits that long for room (files read in order lose nothing to a
        momentarily slow sink); 0 drops at once (live: the loop never waits)."""
        if self._closed:
            return False
        try:
            if wait_s > 0:
                self._queue.put((record, image), timeout=wait_s)
            else:
                self._queue.put_nowait((record, image))
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def renice(self, n: int) -> bool:
        """Run the writer thread ``n`` nicer than the loop (runtime.background_nice)."""
        import os

        from edge_app.runtime.worker_threads import renice_thread

        try:   # the loop's own nice, for the final flush
            self._base_nice = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        except (AttributeError, OSError):
            self._base_nice = None
        return renice_thread(self._thread, n)

    def _restore_priority(self) -> None:
        """Back to the loop's priority for the final flush (without CAP_SYS_NICE or RLIMIT_NICE
        the writer stays nicer and close() waits on its progress)."""
        from edge_app.runtime.worker_threads import set_thread_nice

        if getattr(self, "_base_nice", None) is not None:
            set_thread_nice(self._thread, self._base_nice)

    @property
    def lag(self) -> int:
        """Items waiting to be written."""
        return self._queue.qsize()

    def _run(self) -> None:
        last_flush = time.monotonic()
        while True:
            try:
                item = self._queue.get(timeout=self.flush_every_s or 0.5)
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if item is not None:
                t0 = time.perf_counter()
                try:
                    self._write(*item)
                    self.written += 1
                except Exception as e:  # noqa: BLE001 - one bad write must not kill the output
                    self.errors += 1
                    if self.last_error != str(e):
                        log.error("%s: write failed: %s", self.name, e)
                    self.last_error = str(e)
                self.write_ms_max = max(self.write_ms_max, (time.perf_counter() - t0) * 1000.0)
            now = time.monotonic()
            if self.flush_every_s and now - last_flush >= self.flush_every_s:
                self._safe(self._flush)
                last_flush = now
        self._safe(self._close)

    def _safe(self, fn) -> None:
        try:
            fn()
        except Exception as e:  # noqa: BLE001
            self.errors += 1
            self.last_error = str(e)
            log.error("%s: %s failed: %s", self.name, fn.__name__, e)

    def close(self, timeout: float = 5.0) -> bool:
        """Write what is queued, close the sink; True if that finished. It waits as long as the
        writer makes progress (a slow encoder on a busy CPU still finishes its file) and gives
        up after ``timeout`` seconds without a frame written."""
        if not self._closed:
            self._closed = True
            self._restore_priority()   # the loop is done: nothing left to yield the CPU to
            deadline = time.monotonic() + timeout
            while True:
                try:
                    self._queue.put(_STOP, timeout=0.05)
                    break
                except queue.Full:
                    if time.monotonic() > deadline:
                        # drop the oldest to make room for the stop marker
                        try:
                            self._queue.get_nowait()
                            self.dropped += 1
                        except queue.Empty:
                            pass
            seen, last = self.written, time.monotonic()
            while self._thread.is_alive() and time.monotonic() - last < timeout:
                self._thread.join(min(0.2, max(0.0, timeout - (time.monotonic() - last))))
                if self.written != seen:
                    seen, last = self.written, time.monotonic()
        ok = not self._thread.is_alive()
        if not ok:
            where = getattr(self, "path", None)
            log.warning("%s: closing gave up (the writer made no progress for %.1f s); %d queued frames "
                        "not written", f"{self.name} ({where})" if where else self.name, timeout, self.lag)
        return ok

    def stats(self) -> dict:
        return {"written": self.written, "dropped": self.dropped, "errors": self.errors,
                "lag": self.lag, "write_ms_max": round(self.write_ms_max, 3)}

    # subclasses
    def _write(self, record: dict, image) -> None:
        raise NotImplementedError

    def _flush(self) -> None:
        pass

    def _close(self) -> None:
        pass
