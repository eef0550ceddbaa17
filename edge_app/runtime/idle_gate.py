"""The main loop's idle window, offered to the re-ID workers (runtime/reid_workers.py).

A paced loop works for part of each period and then waits for the next tick. The
scheduler (runtime/pipeline.py) closes the :class:`IdleGate` when a step starts and opens
it for the time left until the next tick when the step ends; a worker asks its
:class:`GateTicket` before each unit of work (one training step, one scoring job) and
starts the unit only when the gate is open and at least the unit's recent duration
(its p95, times a margin) is left of the window, so a unit does not run into the next
step. The step then has the cores (and the GIL) to itself.

Two rules keep the workers alive where the loop gives them no window:
- a worker that has waited ``max_wait_s`` with work in hand runs one unit anyway;
- after such a forced unit, while no window comes, it may run at ``min_share`` of the
  time (a unit of d seconds, then a pause of d * (1 - share) / share).
With no scheduler (tests, replay, an unpaced run) the gate stays open for good.
A rate-capped worker (the trainer's ``max_train_hz``) keeps its average rate: the units a
closed gate held back, up to one loop period's worth, run in the window (:func:`next_unit_time`).
"""
from __future__ import annotations

import collections
import enum
import math
import threading
import time
from typing import Callable, Optional

import numpy as np

DURATIONS_KEPT = 50
MAX_SLEEP_S = 0.25   # a held worker looks at its stop event at least this often


class Admission(enum.Enum):
    WINDOW = "window"      # in the loop's idle window
    FORCED = "forced"      # no window for max_wait_s (or the share after one): run anyway


class IdleGate:
    """Open by default; ``close()`` / ``open_for(s)`` by the loop's scheduler."""

    def __init__(self, max_wait_s: float, min_share: float, margin: float,
                 clock: Callable[[], float] = time.monotonic):
        self.max_wait_s, self.min_share, self.margin = max_wait_s, min_share, margin
        self.clock = clock
        self._cond = threading.Condition()
        self._deadline = math.inf      # no scheduler: open for good
        self.windows = 0
        self.scheduled = False         # a scheduler has used the gate

    def close(self) -> None:
        """The loop's step starts: no new unit may start (units in flight finish)."""
        with self._cond:
            self._deadline = -math.inf
            self.scheduled = True

    def open_for(self, seconds: float) -> None:
        """The step ended; the next one starts in ``seconds`` (the scheduler's clock)."""
        with self._cond:
            self._deadline = self.clock() + max(seconds, 0.0)
            self.windows += 1
            self.scheduled = True
            self._cond.notify_all()

    def open(self) -> None:
        """No scheduler from now on (the loop ended): open for good."""
        with self._cond:
            self._deadline = math.inf
            self._cond.notify_all()

    def remaining(self, now: Optional[float] = None) -> float:
        """Seconds left of the current window (inf: open for good; <= 0: closed)."""
        return self._deadline - (self.clock() if now is None else now)

    def ticket(self) -> "GateTicket":
        return GateTicket(self)


class GateTicket:
    """One worker's admission through the gate and its units' recent durations."""

    def __init__(self, gate: IdleGate):
        self.gate = gate
        self.durations: collections.deque = collections.deque(maxlen=DURATIONS_KEPT)
        self._starved = False          # the last unit was forced and no window came since
        self._share_t = -math.inf      # starved: the next forced unit may start then
        self._estimate = 0.0
        self.counts = collections.Counter()

    def estimate(self) -> float:
        """The time a unit needs (s): the p95 of the recent units (0 before the first);
        computed when a unit ends, not at each look at the gate."""
        return self._estimate

    def decide(self, now: float, waiting_since: float) -> tuple:
        """(Admission or None, seconds to wait before asking again) at ``now`` for a worker
        that has had work in hand since ``waiting_since``."""
        g = self.gate
        left = g.remaining(now)
        need = self.estimate() * g.margin
        if left > 0.0 and left >= need:
            return Admission.WINDOW, 0.0
        due = waiting_since + g.max_wait_s
        if self._starved:
            due = min(due, self._share_t)
        if now >= due:
            return Admission.FORCED, 0.0
        return None, due - now

    def wait(self, stop: threading.Event) -> Optional[Admission]:
        """Block until a unit may start (None: ``stop`` was set)."""
        g = self.gate
        since = g.clock()
        # decide and sleep under the gate's lock: an open_for() between the two is never missed
        with g._cond:
            while not stop.is_set():
                adm, wait_s = self.decide(g.clock(), since)
                if adm is not None:
                    self.counts[adm.value] += 1
                    return adm
                # woken by open_for() and open() (the workers' close); no polling during the step
                g._cond.wait(min(wait_s, MAX_SLEEP_S))
        return None

    def done(self, admission: Optional[Admission], duration_s: float, end: Optional[float] = None) -> None:
        """A unit admitted as ``admission`` took ``duration_s``."""
        self.durations.append(duration_s)
        self._estimate = float(np.percentile(np.fromiter(self.durations, np.float64), 95))
        if admission is Admission.FORCED:
            end = self.gate.clock() if end is None else end
            share = self.gate.min_share
            self._starved = share > 0.0
            self._share_t = end + duration_s * (1.0 - share) / share if share > 0.0 else math.inf
        elif admission is Admission.WINDOW:
            self._starved = False


def next_unit_time(due: float, now: float, min_dt: float, credit_s: float) -> float:
    """When a rate-capped worker (one unit per ``min_dt`` on average) may start its next unit,
    after one that ended at ``now``; ``due`` is when this one was due. Up to ``credit_s`` of
    units held back (a closed gate during the loop's step) may run back to back afterwards,
    in the window, so the gate does not lower the cap's rate; never more."""
    return max(due + min_dt, now - credit_s)
