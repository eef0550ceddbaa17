"""Virtual time for runtime tests: the loop and the frame grabber (real threads, real code) run
on a clock that only moves when every one of them waits, so a run takes no real time waiting,
its periods are exact and its interleaving is the same on every machine and at any load.

The threads that take part (participants) are the one ``call`` starts and the ones made by
``Clock.thread`` (the grabber). Exactly one participant runs at a time. When it waits
(``wait(event, s)``), the waiter due first runs next and time jumps to when it is due: a
waiter whose event is set is due now; ties go to the one that waited first. A participant
that ends hands its turn on the same way. Threads outside (outputs, control, the test body)
run freely and never move time; they must not call ``wait``.
"""
from __future__ import annotations

import itertools
import threading
from typing import Callable, Optional

from edge_app.runtime.clock import Clock

NEVER = threading.Event()   # never set: wait(NEVER, s) is a sleep of s virtual seconds


class VirtualClock:
    def __init__(self, t0: float = 0.0):
        self.t = t0
        self._cv = threading.Condition()
        self._turn: Optional[threading.Thread] = None     # the participant allowed to run
        self._waiting: dict = {}                         # thread -> (due, seq, event)
        self._seq = itertools.count()
        self.participants: set = set()

    # --------------------------------------------------------------- the Clock the runtime gets

    def monotonic(self) -> float:
        return self.t

    def clock(self) -> Clock:
        return Clock(monotonic=self.monotonic, perf=self.monotonic, wait=self.wait, thread=self.thread)

    def sleep(self, seconds: float) -> None:
        """Work that takes ``seconds`` of virtual time (a stage's cost, a camera's frame period)."""
        self.wait(NEVER, seconds)

    def wait(self, event: Optional[threading.Event], seconds: float) -> bool:
        me = threading.current_thread()
        with self._cv:
            if me not in self.participants:
                raise RuntimeError(f"{me.name}: only participant threads may wait on the virtual clock")
            self._waiting[me] = (self.t + max(float(seconds), 0.0), next(self._seq), event or NEVER)
            if self._turn is me:
                self._turn = None
                self._schedule()
            while self._turn is not me:
                self._cv.wait(0.005)   # an event set from outside is seen here
                if self._turn is None:
                    self._schedule()
            del self._waiting[me]
        return bool(event is not None and event.is_set())

    def thread(self, target: Callable[[], None], name: str) -> threading.Thread:
        """A participant thread: it waits for its turn before it runs ``target``."""
        def run():
            with self._cv:
                self._waiting[th] = (self.t, next(self._seq), NEVER)
                if self._turn is None:
                    self._schedule()
                while self._turn is not th:
                    self._cv.wait(0.005)
                    if self._turn is None:
                        self._schedule()
                del self._waiting[th]
            try:
                target()
            finally:
                self._leave(th)
        th = threading.Thread(target=run, name=name, daemon=True)
        with self._cv:
            self.participants.add(th)
        return th

    # --------------------------------------------------------------- running a test body

    def call(self, fn: Callable, *args, timeout_s: float = 120.0, **kwargs):
        """Run ``fn`` as the first participant (it has the turn first); return its result.
        ``timeout_s`` of real time only guards against a hang (a deadlock fails the test)."""
        box: dict = {}

        def body():
            try:
                box["value"] = fn(*args, **kwargs)
            except BaseException as e:  # noqa: BLE001 - re-raised in the caller
                box["error"] = e
        th = self.thread(body, "virtual-main")
        th.start()
        th.join(timeout_s)
        if th.is_alive():
            raise AssertionError(f"hung on the virtual clock at t = {self.t:.3f} s (waiting: "
                                 f"{sorted(t.name for t in self._waiting)})")
        if "error" in box:
            raise box["error"]
        return box.get("value")

    # --------------------------------------------------------------- scheduling

    def _schedule(self) -> None:
        """Give the turn to the waiter due first (called with the lock held, nobody's turn)."""
        if not self._waiting:
            return
        def due(item):
            _, (t, seq, ev) = item
            return (self.t if ev.is_set() else t, seq)
        th, _ = min(self._waiting.items(), key=due)
        self.t = max(self.t, due((th, self._waiting[th]))[0])
        self._turn = th
        self._cv.notify_all()

    def _leave(self, th: threading.Thread) -> None:
        with self._cv:
            self.participants.discard(th)
            self._waiting.pop(th, None)
            if self._turn is th:
                self._turn = None
                self._schedule()
