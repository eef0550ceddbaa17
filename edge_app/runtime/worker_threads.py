"""Thread hand-over and supervision for the target's re-ID workers (runtime/reid_workers.py):
a one-slot latest-wins :class:`Mailbox`, a drop-oldest :class:`BoundedQueue`, a daemon
:class:`Worker` restarted with doubling back-off, and the BLAS thread cap."""
from __future__ import annotations

import collections
import logging
import os
import threading
import time
from typing import Optional

log = logging.getLogger("edge_app.runtime.reid_workers")   # the workers' log, as before the split
MAX_BACKOFF_S = 30.0


def cap_blas_threads(n: int) -> None:
    """Limit BLAS threads (process-wide in OpenBLAS: fine, every matrix here is small)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: without it BLAS keeps its default
        return
    threadpool_limits(limits=n, user_api="blas")


def _own_thread_id(thread: Optional[threading.Thread]) -> Optional[int]:
    """The OS id of a live thread of this process (an ended thread's id may name another
    thread, or another process)."""
    if thread is None or thread.native_id is None or not thread.is_alive():
        return None
    return thread.native_id if os.path.exists(f"/proc/self/task/{thread.native_id}") else None


def set_thread_nice(thread: Optional[threading.Thread], value: int) -> bool:
    """Give a live ``thread`` of ours the nice ``value`` (Linux keeps one per thread; raising
    it needs no privilege, lowering it needs CAP_SYS_NICE or RLIMIT_NICE). False where the OS
    does not allow it (then nothing changes)."""
    tid = _own_thread_id(thread)
    if tid is None:
        return False
    try:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, value))
        return True
    except (AttributeError, OSError) as e:   # not Linux, no privilege, or the thread just ended
        log.debug("cannot renice %s: %s", thread.name, e)
        return False


def renice_thread(thread: Optional[threading.Thread], n: int) -> bool:
    """Make a started ``thread`` ``n`` nicer than it is; see :func:`set_thread_nice`."""
    if n <= 0 or thread is None or thread.native_id is None:
        return n <= 0
    tid = _own_thread_id(thread)
    try:
        return tid is not None and set_thread_nice(thread, os.getpriority(os.PRIO_PROCESS, tid) + n)
    except (AttributeError, OSError):
        return False


class Mailbox:
    """One-slot, latest-wins hand-over between threads; ``put`` never blocks."""

    def __init__(self):
        self._cond = threading.Condition()
        self._item = None
        self.overwritten = 0

    def put(self, item) -> None:
        with self._cond:
            if self._item is not None:
                self.overwritten += 1
            self._item = item
            self._cond.notify()

    def take(self, timeout: Optional[float] = None):
        with self._cond:
            if self._item is None and timeout:
                self._cond.wait(timeout)
            item, self._item = self._item, None
            return item


class BoundedQueue:
    """FIFO of at most ``size`` items; a full queue drops its oldest item."""

    def __init__(self, size: int):
        self._cond = threading.Condition()
        self._items = collections.deque(maxlen=size)
        self.dropped = 0

    def put(self, item) -> None:
        with self._cond:
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append(item)
            self._cond.notify()

    def drain(self, timeout: Optional[float] = None) -> list:
        with self._cond:
            if not self._items and timeout:
                self._cond.wait(timeout)
            items = list(self._items)
            self._items.clear()
            return items

    def __len__(self) -> int:
        return len(self._items)



class Worker:
    """A daemon thread running ``loop(stop_event)``, restarted with back-off when it dies."""

    def __init__(self, name: str, loop, backoff_s: float, nice: int = 0):
        self.name, self.loop, self.backoff0 = name, loop, backoff_s
        self.nice = nice   # how much nicer than the loop it runs (runtime.background_nice)
        self.stop = threading.Event()
        self.thread: Optional[threading.Thread] = None
        self.restarts = 0
        self.last_error: Optional[str] = None
        self._backoff = backoff_s
        self._retry_at = 0.0

    def start(self) -> None:
        self.thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self.thread.start()
        renice_thread(self.thread, self.nice)

    def _run(self) -> None:
        try:
            self.loop(self.stop)
        except Exception as e:  # noqa: BLE001 - recorded and restarted by supervise()
            self.last_error = f"{type(e).__name__}: {e}"
            log.exception("%s worker died", self.name)

    @property
    def alive(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    def supervise(self, on_restart=None) -> None:
        """Called from the main loop: restart a dead worker once its back-off has passed."""
        if self.alive or self.stop.is_set():
            return
        now = time.monotonic()
        if self._retry_at == 0.0:
            self._retry_at = now + self._backoff
            return
        if now >= self._retry_at:
            self.restarts += 1
            self._backoff = min(self._backoff * 2 if self._backoff else 0.1, MAX_BACKOFF_S)
            self._retry_at = 0.0
            if on_restart is not None:
                on_restart()
            self.start()
