"""Per-stage statistics and run counters (runtime/timing.py)."""
import json

import numpy as np
import pytest

from edge_app.runtime.timing import RunTiming, StageStats, Stopwatch


def test_stage_stats_match_numpy():
    rng = np.random.default_rng(0)
    x = rng.gamma(2.0, 10.0, size=500)
    st = StageStats(window=1000)
    for v in x:
        st.add(v)
    s = st.summary()
    assert s["n"] == 500
    assert s["mean"] == pytest.approx(x.mean(), abs=1e-3)
    assert s["std"] == pytest.approx(x.std(), abs=1e-3)
    assert s["min"] == pytest.approx(x.min(), abs=1e-3)
    assert s["max"] == pytest.approx(x.max(), abs=1e-3)
    for q in (50, 95, 99):
        assert s[f"p{q}"] == pytest.approx(np.percentile(x, q), abs=1e-3)


def test_percentiles_use_the_window_moments_use_everything():
    st = StageStats(window=10)
    for v in [1000.0] * 10 + [1.0] * 10:
        st.add(v)
    s = st.summary()
    assert s["n"] == 20
    assert s["p99"] == 1.0           # only the latest 10 samples
    assert s["max"] == 1000.0        # whole run
    assert s["mean"] == pytest.approx(500.5)


def test_empty_stage_reports_none_not_zero():
    s = StageStats().summary()
    assert s["n"] == 0 and s["mean"] is None and s["p95"] is None


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_deadline_misses_hz_and_realtime_lag():
    clock = FakeClock()
    rt = RunTiming(rate_hz=5.0, clock=clock)
    works = [50.0, 250.0, 199.0, 201.0]  # budget 200 ms: two misses
    for i, w in enumerate(works):
        clock.t += 0.2
        rt.frame_done(w, e2e_ms=w + 10, media_t=i * 0.1)   # media runs at half speed
    doc = rt.summary()
    assert doc["deadline_misses"] == 2
    assert doc["deadline_miss_rate"] == pytest.approx(0.5)
    assert doc["achieved_hz"] == pytest.approx(4 / 0.8)
    # wall 0.6 s after the first frame, media 0.3 s: 0.3 s behind
    assert doc["realtime_lag_s"] == pytest.approx(0.3)
    assert doc["e2e_latency"]["max"] == pytest.approx(260.0)
    json.dumps(doc, allow_nan=False)  # timing.json must be strict JSON


def test_looping_media_clock_keeps_rising():
    clock = FakeClock()
    rt = RunTiming(rate_hz=5.0, clock=clock)
    for t in [0.0, 0.2, 0.4, 0.0, 0.2]:      # a looped file restarts at 0
        clock.t += 0.2
        rt.frame_done(10.0, None, media_t=t)
    assert rt.summary()["media_seconds"] == pytest.approx(0.8)
    assert rt.realtime_lag_s == pytest.approx(0.0)


def test_reset_forgets_warmup():
    rt = RunTiming(rate_hz=5.0)
    rt.add("detect", 900.0)
    rt.frame_done(900.0, 900.0)
    rt.reset()
    rt.add("detect", 10.0)
    rt.frame_done(10.0, 12.0)
    doc = rt.summary()
    assert doc["frames"] == 1 and doc["deadline_misses"] == 0
    assert doc["stages"]["detect"]["max"] == 10.0


def test_stopwatch_records_stage_and_last():
    rt = RunTiming(rate_hz=5.0)
    sw = Stopwatch(rt)
    sw.start_frame()
    with sw("detect"):
        sum(range(10000))
    sw.record("track", 2.5)
    assert set(sw.last) == {"detect", "track"}
    assert rt.stages["detect"].n == 1 and rt.stages["detect"].min > 0
    assert rt.summary()["stages"]["track"]["mean"] == 2.5
    line = rt.status_line()
    assert "detect=" in line and "hz=" in line
