"""The runtime's clock, injectable: the scheduler and the frame grabber read time, wait and
start their thread only through it, so a test can run the loop (and the grabber thread) on
virtual time (tests/virtual_clock.py: no sleeps, exact periods, deterministic)."""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable


def _wait(event: threading.Event, seconds: float) -> bool:
    return event.wait(seconds)


def _thread(target: Callable[[], None], name: str) -> threading.Thread:
    return threading.Thread(target=target, name=name, daemon=True)


@dataclass(frozen=True)
class Clock:
    """``monotonic()`` seconds, ``perf()`` for work durations, ``wait(event, s)`` (True when
    the event is set; a fake clock advances by ``s`` instead of sleeping), ``thread(target,
    name)`` a daemon thread, not started (a virtual clock schedules it with the others)."""

    monotonic: Callable[[], float] = time.monotonic
    perf: Callable[[], float] = time.perf_counter
    wait: Callable[[threading.Event, float], bool] = _wait
    thread: Callable[[Callable[[], None], str], threading.Thread] = _thread


REAL_CLOCK = Clock()
