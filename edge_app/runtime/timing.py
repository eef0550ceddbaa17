"""Per-stage timing statistics and the run's counters (what ``timing.json`` holds).

n, mean, std, min and max cover every sample of the run (Welford's running moments, so a
service that runs for months keeps O(1) memory); percentiles are computed over the latest
``window`` samples. Times are milliseconds.
"""
from __future__ import annotations

import math
import time
from typing import Optional

import numpy as np

# Stage names of the main loop (DESIGN.md) and of the workers (OCBP Table II: ReID, Train).
LOOP_STAGES = ("capture", "detect", "embed", "track", "groups", "target", "output")
WORKER_STAGES = ("reid", "train")
PERCENTILES = (50, 95, 99)


class StageStats:
    """Running statistics of one stage's durations (ms)."""

    def __init__(self, window: int = 20000):
        self.n = 0
        self._mean = 0.0
        self._m2 = 0.0
        self.min = math.inf
        self.max = -math.inf
        # ring buffer of the latest samples: fixed memory (8 bytes each) for a months-long run
        self._ring = np.zeros(window, np.float64)
        self._next = 0

    def add(self, ms: float) -> None:
        ms = float(ms)
        self.n += 1
        delta = ms - self._mean
        self._mean += delta / self.n
        self._m2 += delta * (ms - self._mean)
        self.min = min(self.min, ms)
        self.max = max(self.max, ms)
        self._ring[self._next % len(self._ring)] = ms
        self._next += 1

    @property
    def recent(self) -> np.ndarray:
        """The latest samples (at most ``window``), oldest first."""
        n = len(self._ring)
        if self._next <= n:
            return self._ring[:self._next].copy()
        i = self._next % n
        return np.concatenate([self._ring[i:], self._ring[:i]])

    @property
    def mean(self) -> float:
        return self._mean if self.n else math.nan

    @property
    def std(self) -> float:
        # population std, like numpy's default; 0 for a single sample
        return math.sqrt(self._m2 / self.n) if self.n else math.nan

    def percentile(self, q: float) -> float:
        if not self.n:
            return math.nan
        return float(np.percentile(self._ring[:min(self._next, len(self._ring))], q))

    def summary(self) -> dict:
        """``{n, mean, std, min, p50, p95, p99, max}`` in ms (None where there is no sample)."""
        if not self.n:
            return {"n": 0, "mean": None, "std": None, "min": None, "p50": None, "p95": None,
                    "p99": None, "max": None}
        p50, p95, p99 = np.percentile(self._ring[:min(self._next, len(self._ring))], PERCENTILES)
        r = lambda v: round(float(v), 3)  # noqa: E731
        return {"n": self.n, "mean": r(self.mean), "std": r(self.std), "min": r(self.min),
                "p50": r(p50), "p95": r(p95), "p99": r(p99), "max": r(self.max)}


class RunTiming:
    """Stage statistics, end-to-end latency and counters of one pipeline run."""

    def __init__(self, rate_hz: float, window: int = 20000, clock=time.monotonic):
        self.rate_hz = float(rate_hz)
        self.period_ms = 1000.0 / self.rate_hz
        self.window = window
        self.clock = clock
        self.stages: dict[str, StageStats] = {}
        self.e2e = StageStats(window)        # capture -> publish
        self.iteration = StageStats(window)  # one loop iteration's work
        self.reset()

    def reset(self) -> None:
        """Forget everything (profile: drop the warm-up)."""
        self.stages = {}
        self.e2e = StageStats(self.window)
        self.iteration = StageStats(self.window)
        self.frame_end = StageStats(self.window)   # seconds since the start at each published frame
        self.frames = 0
        self.deadline_misses = 0
        self.dropped_frames = 0
        self.unreadable_frames = 0
        self.t_start = self.clock()
        self.t_last = self.t_start
        self.media_start: Optional[float] = None
        self.media_last: Optional[float] = None
        self.media_offset = 0.0  # a looping file restarts its clock; keep media time rising
        self.media_step = 0.0
        self.realtime_lag_s = 0.0

    def add(self, stage: str, ms: float) -> None:
        st = self.stages.get(stage)
        if st is None:
            st = self.stages[stage] = StageStats(self.window)
        st.add(ms)

    def frame_done(self, work_ms: float, e2e_ms: Optional[float], media_t: Optional[float] = None) -> bool:
        """Count one published frame; returns True when it missed the loop's deadline."""
        self.frames += 1
        now = self.clock()
        self.t_last = now
        self.iteration.add(work_ms)
        self.frame_end.add(now - self.t_start)
        if e2e_ms is not None:
            self.e2e.add(e2e_ms)
        if media_t is not None:
            if self.media_start is None:
                self.media_start = media_t
                self.wall_at_media_start = now
            elif media_t + self.media_offset < self.media_last:
                # one frame step past the last frame, as the file's previous step was
                self.media_offset = self.media_last - media_t + self.media_step
            media_t += self.media_offset
            if self.media_last is not None and media_t > self.media_last:
                self.media_step = media_t - self.media_last
            self.media_last = media_t
            # how far processing trails the source's own clock (files read in order)
            self.realtime_lag_s = (now - self.wall_at_media_start) - (media_t - self.media_start)
        missed = work_ms > self.period_ms
        if missed:
            self.deadline_misses += 1
        return missed

    # ------------------------------------------------------------------ reports

    @property
    def elapsed_s(self) -> float:
        return max(self.clock() - self.t_start, 1e-9)

    @property
    def achieved_hz(self) -> float:
        """Published frames per wall-clock second since the start (or the last reset)."""
        return self.frames / self.elapsed_s if self.frames else 0.0

    def summary(self, workers: Optional[dict] = None, extra: Optional[dict] = None) -> dict:
        """The ``timing.json`` document (stage stats in ms plus counters)."""
        stages = {name: self.stages[name].summary() for name in LOOP_STAGES if name in self.stages}
        stages.update({k: v.summary() for k, v in self.stages.items() if k not in stages})
        workers = dict(workers or {})
        for name in WORKER_STAGES:
            samples = workers.get(f"{name}_ms")
            if isinstance(samples, StageStats):
                stages[name] = samples.summary()
        media = None
        if self.media_start is not None and self.media_last is not None:
            media = self.media_last - self.media_start
        doc = {
            "rate_hz": self.rate_hz,
            "budget_ms": round(self.period_ms, 3),
            "frames": self.frames,
            "elapsed_s": round(self.elapsed_s, 3),
            "achieved_hz": round(self.achieved_hz, 4),
            "stages": stages,
            "iteration": self.iteration.summary(),
            "e2e_latency": self.e2e.summary(),
            "deadline_misses": self.deadline_misses,
            "deadline_miss_rate": round(self.deadline_misses / self.frames, 5) if self.frames else 0.0,
            "dropped_frames": self.dropped_frames,
            "unreadable_frames": self.unreadable_frames,
            "media_seconds": None if media is None else round(media, 3),
            "realtime_lag_s": round(self.realtime_lag_s, 3),
            "workers": {k: v for k, v in workers.items() if not isinstance(v, StageStats)},
        }
        if extra:
            doc.update(extra)
        return doc

    def samples(self) -> dict:
        """The latest samples (what the plots show): stage ms, iteration and end-to-end ms,
        and each published frame's time (s since the start)."""
        r = lambda a: [round(float(v), 3) for v in a]  # noqa: E731
        stage_ms = {name: r(self.stages[name].recent) for name in LOOP_STAGES if name in self.stages}
        stage_ms.update({k: r(v.recent) for k, v in self.stages.items() if k not in stage_ms})
        stage_ms["iteration"] = r(self.iteration.recent)
        if self.e2e.n:
            stage_ms["e2e"] = r(self.e2e.recent)
        return {"stage_ms": stage_ms, "frame_end_s": [round(float(v), 4) for v in self.frame_end.recent]}

    def status_line(self, workers: Optional[dict] = None) -> str:
        """One line for the periodic log."""
        parts = [f"frames={self.frames}", f"hz={self.achieved_hz:.2f}"]
        for name in LOOP_STAGES:
            st = self.stages.get(name)
            if st is not None and st.n:
                parts.append(f"{name}={st.percentile(50):.1f}ms")
        if self.e2e.n:
            parts.append(f"e2e_p95={self.e2e.percentile(95):.1f}ms")
        parts += [f"misses={self.deadline_misses}", f"dropped={self.dropped_frames}"]
        w = workers or {}
        if w.get("train_steps_per_s") is not None:
            parts.append(f"train={float(w['train_steps_per_s']):.1f}steps/s")
        lag = (w.get("reid_lag_ms") or {}).get("p95")
        if lag is not None:
            parts.append(f"reid_lag_p95={lag:.0f}ms")
        if w.get("output_queue_lag"):
            parts.append(f"out_lag={w['output_queue_lag']}")
        return " ".join(parts)


class Stopwatch:
    """``with sw("detect"):`` adds the block's duration (on ``perf``, the loop's clock) to a
    RunTiming and to ``last``."""

    def __init__(self, timing: RunTiming, perf=time.perf_counter):
        self.timing = timing
        self.perf = perf
        self.last: dict[str, float] = {}

    def start_frame(self) -> None:
        self.last = {}

    def record(self, stage: str, ms: float) -> None:
        self.last[stage] = self.last.get(stage, 0.0) + ms
        self.timing.add(stage, ms)

    def __call__(self, stage: str):
        return _Block(self, stage)


class _Block:
    __slots__ = ("sw", "stage", "t0")

    def __init__(self, sw: Stopwatch, stage: str):
        self.sw, self.stage = sw, stage

    def __enter__(self):
        self.t0 = self.sw.perf()
        return self

    def __exit__(self, *exc):
        self.sw.record(self.stage, (self.sw.perf() - self.t0) * 1000.0)
        return False
