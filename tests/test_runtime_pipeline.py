"""The main loop: pacing, frame policies, slow outputs, failures, reports (runtime/pipeline.py).

Sources and the detector are test doubles with exact timing (tests/runtime_fakes.py);
the tracker and the group pipeline are the real ones. The realtime policy (the real grabber
thread and the loop) runs on virtual time (tests/virtual_clock.py): exact periods, the same
figures at any load; one test runs it on the real clock (marked realtime). The end-to-end
test at the bottom runs the real models on vtest.avi when they are exported.
"""
import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from edge_app.runtime.outputs import open_outputs
from edge_app.runtime.outputs.base import ThreadedOutput
from edge_app.runtime.entry import format_profile, profile_pipeline, run_pipeline
from edge_app.runtime.pipeline import Pipeline, RunRequest
from edge_app.runtime.frame_policy import SLICE_S
from runtime_fakes import SyntheticSource, TimedDetector, make_stages, sort_config
from virtual_clock import VirtualClock

ROOT = Path(__file__).resolve().parents[1]


def _run(cfg, source, out_dir=None, cost_s=0.0, outputs=None, **req):
    stages = make_stages(cfg, cost_s)
    outs = outputs if outputs is not None else open_outputs(cfg.outputs, out_dir, 25.0)
    pipe = Pipeline(cfg, stages, source, outs, RunRequest("synthetic", out_dir, **req))
    return pipe, pipe.run()


def _lines(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines()]


def _run_virtual(cfg, fps, cost_s=0.0, outputs=(), stop=None, **req):
    """A realtime run on virtual time: a live camera at ``fps``, ``cost_s`` of detector work."""
    vc = VirtualClock()
    src = SyntheticSource(fps=fps, live=True, clock=vc)
    pipe = Pipeline(cfg, make_stages(cfg, cost_s, clock=vc), src, list(outputs), RunRequest("synthetic", **req),
                    clock=vc.clock())
    return vc, src, pipe, vc.call(pipe.run, stop)


def test_realtime_5hz_over_a_fast_camera_takes_the_newest_frame_and_drops_the_rest():
    cfg = sort_config(runtime={"rate_hz": 5.0, "realtime": True})
    vc, src, pipe, s = _run_virtual(cfg, 100.0, cost_s=0.02, max_seconds=2.0)   # camera 20x the loop
    assert s["mode"] == "realtime"
    # the first frame arrives at 10 ms, then one every 200 ms tick until 2 s have passed
    assert s["frames"] == 11 and s["deadline_misses"] == 0
    assert s["achieved_hz"] == pytest.approx(11 / 2.21, rel=1e-3)
    g = pipe.grabber
    assert g.delivered == 221 and s["dropped_frames"] == g.delivered - s["frames"] - (1 if g._fresh else 0) == 209
    # newest frame: taken at most one camera period (10 ms) after its capture, plus 20 ms of work
    assert s["e2e_latency"]["min"] == pytest.approx(20.0) and s["e2e_latency"]["max"] == pytest.approx(30.0)
    assert s["stages"]["detect"]["max"] == pytest.approx(20.0)   # the stage's cost, on the loop's clock


@pytest.mark.realtime   # the one real-clock run of the grabber thread and the loop (OS scheduling, GIL)
def test_realtime_5hz_over_fast_source_drops_frames_and_holds_rate():
    cfg = sort_config(runtime={"rate_hz": 5.0, "realtime": True})
    src = SyntheticSource(fps=100.0, live=True)       # 20x faster than the loop
    pipe, s = _run(cfg, src, cost_s=0.02, max_seconds=2.0)
    assert s["mode"] == "realtime"
    assert 9 <= s["frames"] <= 11                       # 2 s at 5 Hz
    assert s["achieved_hz"] == pytest.approx(5.0, rel=0.06)
    assert s["deadline_misses"] == 0
    # the loop took ~10 of ~200 frames: the rest were dropped, never queued (a loaded machine's camera
    # thread delivers fewer than 200, so the bound is relative to the frames taken)
    assert s["dropped_frames"] >= 10 * s["frames"]
    g = pipe.grabber
    assert s["dropped_frames"] == g.delivered - s["frames"] - (1 if g._fresh else 0)
    # newest frame: the frame a tick takes is at most a few camera periods old
    assert s["e2e_latency"]["p95"] < 20 + 3 * 10 + 15


def test_ordered_file_source_reads_every_frame_in_order(tmp_path):
    cfg = sort_config()                                  # realtime: auto -> ordered for a file
    src = SyntheticSource(n=25)
    _, s = _run(cfg, src, str(tmp_path))
    assert s["mode"] == "ordered" and s["frames"] == 25 and s["dropped_frames"] == 0
    recs = _lines(tmp_path / "frames.jsonl")
    assert [r["frame"] for r in recs] == list(range(25))
    # the real tracker ran: two stable ids, the real grouping put them in one group
    assert {p["id"] for p in recs[-1]["persons"]} == {1, 2}
    assert recs[-1]["groups"] and sorted(recs[-1]["groups"][0]["members"]) == [1, 2]
    assert set(recs[-1]["timing_ms"]) >= {"capture", "detect", "track", "groups", "output"}
    timing = json.loads((tmp_path / "timing.json").read_text())
    for key in ("stages", "e2e_latency", "achieved_hz", "dropped_frames", "deadline_misses",
                "worker_queue_lag", "train_steps_per_s", "providers", "realtime_lag_s"):
        assert key in timing
    for stage in ("capture", "detect", "track", "groups", "target", "output"):
        assert set(timing["stages"][stage]) == {"n", "mean", "std", "min", "p50", "p95", "p99", "max"}
        assert timing["stages"][stage]["n"] == 25


def test_overrunning_stage_counts_deadline_misses_without_bursting():
    cfg = sort_config(runtime={"rate_hz": 10.0, "realtime": True})
    vc = VirtualClock()
    starts = []

    class Overrunning(TimedDetector):   # 150 ms of work for 5 frames (100 ms budget), then 20 ms
        def detect(self, bgr, frame_index=-1):
            starts.append(vc.monotonic())
            vc.sleep(0.15 if len(starts) <= 5 else 0.02)
            return super().detect(bgr, frame_index)

    stages = make_stages(cfg)
    stages.detector = Overrunning()
    pipe = Pipeline(cfg, stages, SyntheticSource(fps=200.0, live=True, clock=vc), [],
                    RunRequest("synthetic", max_seconds=1.5), clock=vc.clock())
    s = vc.call(pipe.run)
    assert s["deadline_misses"] == 5 and s["frames"] == 13
    gaps = [round(b - a, 9) for a, b in zip(starts, starts[1:])]
    # an overrun starts the next frame at once; after the last one the ticks restart from
    # there, one every 100 ms: never a burst to catch up the missed ticks
    assert gaps[:4] == [0.15] * 4 and gaps[4:] == [0.15] + [0.1] * (len(gaps) - 5)


class SlowOutput(ThreadedOutput):
    """A consumer stuck on its first frame until ``gate`` opens (a stuck disk or network);
    records the wait the loop allowed each submit."""

    name = "slow"
    wants_image = True

    def __init__(self):
        self.seen = 0
        self.gate = threading.Event()
        self.waits = []
        super().__init__(queue_size=2)

    def submit(self, record, image=None, wait=0.0):
        self.waits.append(wait)
        return super().submit(record, image, wait)

    def _write(self, record, image):
        self.gate.wait(10)
        self.seen += 1


def test_slow_output_does_not_slow_the_loop():
    cfg = sort_config(runtime={"rate_hz": 10.0, "realtime": True, "worker_join_timeout_s": 0.2})
    slow = SlowOutput()
    try:
        _, _, _, s = _run_virtual(cfg, 100.0, cost_s=0.005, outputs=[slow], max_seconds=1.5)
    finally:
        slow.gate.set()
    assert s["frames"] == 15 and s["deadline_misses"] == 0
    assert s["achieved_hz"] == pytest.approx(10.0, rel=0.01)
    assert slow.waits == [0.0] * s["frames"]             # realtime: no submit may wait on the sink
    out = s["outputs"]["slow"]
    # two queued (plus one in the stuck write, once the sink's own real thread has taken it),
    # every other one dropped and counted
    assert s["frames"] - 3 <= out["dropped"] <= s["frames"] - 2
    assert out["written"] + out["dropped"] + out["lag"] <= s["frames"]


def test_source_failing_mid_run_ends_cleanly_with_outputs_intact(tmp_path):
    cfg = sort_config(outputs={"mcap": True})
    src = SyntheticSource(fail_after=12)
    _, s = _run(cfg, src, str(tmp_path))
    assert s["frames"] == 12 and "vanished" in s["source_error"]
    assert len(_lines(tmp_path / "frames.jsonl")) == 12
    from edge_app.runtime.outputs.mcap_results import read_results

    assert [r["frame"] for r in read_results(tmp_path / "results.mcap")] == list(range(12))
    assert src.closed


class FlakyDetector(TimedDetector):
    def detect(self, bgr, frame_index=-1):
        if frame_index in (3, 4):
            raise ValueError("corrupt tensor")
        return super().detect(bgr, frame_index)


def test_a_frame_that_fails_is_logged_counted_and_skipped(tmp_path, caplog):
    cfg = sort_config()
    stages = make_stages(cfg)
    stages.detector = FlakyDetector()
    pipe = Pipeline(cfg, stages, SyntheticSource(n=10), open_outputs(cfg.outputs, str(tmp_path), 25.0),
                    RunRequest("synthetic", str(tmp_path)))
    s = pipe.run()
    assert s["frame_errors"] == 2 and s["frames"] == 8
    assert [r["frame"] for r in _lines(tmp_path / "frames.jsonl")] == [0, 1, 2, 5, 6, 7, 8, 9]
    assert any("frame 3" in r.getMessage() for r in caplog.records)


def test_too_many_failures_in_a_row_end_the_run(tmp_path):
    cfg = sort_config(runtime={"max_consecutive_errors": 3})
    stages = make_stages(cfg)

    class Broken(TimedDetector):
        def detect(self, bgr, frame_index=-1):
            raise ValueError("model gone")

    stages.detector = Broken()
    outs = open_outputs(cfg.outputs, str(tmp_path), 25.0)
    pipe = Pipeline(cfg, stages, SyntheticSource(n=50), outs, RunRequest("synthetic", str(tmp_path)))
    with pytest.raises(RuntimeError, match="3 frames in a row failed"):
        pipe.run()
    assert (tmp_path / "timing.json").exists()         # shut down properly anyway


def test_stop_event_ends_a_realtime_run_promptly():
    cfg = sort_config(runtime={"rate_hz": 5.0, "realtime": True})
    stop = threading.Event()
    vc = VirtualClock()
    src = SyntheticSource(fps=30.0, live=True, clock=vc)
    pipe = Pipeline(cfg, make_stages(cfg), src, [], RunRequest("synthetic"), clock=vc.clock())
    ended = {}

    def body():
        def stopper():   # the stop signal 0.5 s into the run
            vc.sleep(0.5)
            stop.set()
        vc.thread(stopper, "stopper").start()
        s = pipe.run(stop)
        ended["t"] = vc.monotonic()
        return s
    s = vc.call(body)
    # frames at the 0, 0.2 and 0.4 s ticks; the loop sleeps in slices, so it sees the stop at once
    assert s["frames"] == 3 and src.closed
    assert 0.5 <= ended["t"] <= 0.5 + SLICE_S


def test_profile_excludes_warmup_and_reports_the_contract_keys(tmp_path):
    cfg = sort_config(runtime={"rate_hz": 5.0})
    vc = VirtualClock()

    class SlowFirst(TimedDetector):
        def detect(self, bgr, frame_index=-1):
            vc.sleep(0.3 if frame_index < 2 else 0.001)   # a slow warm-up (virtual time)
            return super().detect(bgr, frame_index)

    stages = make_stages(cfg)
    stages.detector = SlowFirst()
    path = tmp_path / "p.json"
    rep = vc.call(profile_pipeline, cfg, "synthetic", frames=10, warmup=2, json_path=str(path),
                  stages=stages, source=SyntheticSource(n=100), clock=vc.clock())
    assert rep["frames"] == 10 and rep["stages"]["detect"]["n"] == 10
    assert rep["stages"]["detect"]["max"] == pytest.approx(1.0)   # warm-up (300 ms) not in the statistics
    on_disk = json.loads(path.read_text())
    for key in ("hz", "providers", "stages", "deadline_miss_rate", "e2e_p95_ms", "dropped_frames", "rss_mb"):
        assert key in on_disk
    assert on_disk["rss_mb"] > 10
    text = format_profile(rep)
    assert "detect" in text and "budget" in text and "%" in text


# ---------------------------------------------------------------- real models, real video

def test_run_pipeline_end_to_end_on_vtest(tmp_path, vtest, models_dir):
    from edge_app.config import config_from_dict

    video = str(vtest)
    cfg = config_from_dict({"export": {"models_dir": str(models_dir)}, "reid": {"enabled": False}})
    s = run_pipeline(cfg, video, str(tmp_path), max_frames=6, save_video=True)
    recs = _lines(tmp_path / "frames.jsonl")
    assert [r["frame"] for r in recs] == list(range(6)) and s["frames"] == 6
    for r in recs:                                          # a tracker ran: every person has an id
        assert all(isinstance(p["id"], int) and len(p["box"]) == 4 for p in r["persons"])
        assert r["timing_ms"]["detect"] > 0 and "embed" in r["timing_ms"]
    assert "cpu" in s["providers"]
    assert (tmp_path / "annotated.webm").stat().st_size > 10_000
    import cv2

    cap = cv2.VideoCapture(str(tmp_path / "annotated.webm"))
    fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode()
    assert fourcc == "VP80"                                 # the default: VP9 cannot keep 5 fps here
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 6
    assert np.isfinite(json.loads((tmp_path / "timing.json").read_text())["stages"]["detect"]["p95"])


class Slowish(ThreadedOutput):
    name = "slowish"

    def __init__(self):
        self.frames = []
        super().__init__(queue_size=2)

    def _write(self, record, image):
        time.sleep(0.03)
        self.frames.append(record["frame"])


def test_ordered_mode_waits_for_a_slow_output_instead_of_losing_lines():
    cfg = sort_config()
    out = Slowish()
    _, s = _run(cfg, SyntheticSource(n=20), outputs=[out])
    assert out.frames == list(range(20)) and s["outputs"]["slowish"]["dropped"] == 0
