"""Inference faults: a provider that fails at run time (the next provider takes over and
it is reported), an exception inside a stage (the frame is skipped and counted, the loop
goes on), a re-ID worker that dies (restarted; degraded meanwhile, never a wrong target)."""
import time

import numpy as np
import pytest

from edge_app.inference.pose import PoseDetector
from edge_app.inference.session import FallbackSession
from edge_app.runtime.outputs import open_outputs
from edge_app.runtime.pipeline import Pipeline, RunRequest
from edge_app.types import Frame, Track
from runtime_fakes import SyntheticSource, make_stages, sort_config


class GpuThatDies:
    """Stands in for a CUDA/TensorRT session whose device fails after ``ok_runs`` runs."""

    def __init__(self, real, ok_runs):
        self.real, self.ok_runs, self.runs = real, ok_runs, 0

    def run(self, names, feed, run_options=None):
        self.runs += 1
        if self.runs > self.ok_runs:
            raise RuntimeError("CUDA error: an illegal memory access was encountered (injected)")
        return self.real.run(names, feed, run_options)

    def get_inputs(self):
        return self.real.get_inputs()


def test_provider_failing_at_run_time_falls_back_and_reports_it(models_dir, cfg, bus_bgr, detector):
    from dataclasses import replace

    reference = detector.detect(bus_bgr)
    det = PoseDetector(models_dir, cfg.detector, cfg.inference)
    fs = det.session
    assert isinstance(fs, FallbackSession)
    # pretend the session runs on CUDA (configured: cuda, then cpu) and the GPU dies on run 2
    fs.settings = replace(cfg.inference, providers=["cuda", "cpu"])
    fs.info.providers = ["cuda"]
    fs.session = GpuThatDies(fs.session, ok_runs=1)
    first = det.detect(bus_bgr)
    second = det.detect(bus_bgr)                       # fails on "cuda", answered on cpu
    for got in (first, second):
        assert len(got) == len(reference) and np.allclose(got.boxes, reference.boxes, atol=1e-3)
    assert det.info.providers == ["cpu"]
    fb = det.info.runtime_fallbacks
    assert len(fb) == 1 and fb[0]["from"] == "cuda" and fb[0]["to"] == "cpu" and "illegal memory" in fb[0]["error"]
    assert "failed at run time" in det.info.skipped["cuda"]
    assert det.info.to_json()["runtime_fallbacks"] == fb            # lands in timing.json's sessions


def test_failure_on_the_last_provider_is_raised_for_the_loop_to_skip(models_dir, cfg, bus_bgr):
    det = PoseDetector(models_dir, cfg.detector, cfg.inference)
    det.session.session = GpuThatDies(det.session.session, ok_runs=0)
    det.session.info.providers = ["cpu"]
    with pytest.raises(RuntimeError, match="illegal memory"):
        det.detect(bus_bgr)
    assert det.info.runtime_fallbacks == []


class FailsInStage:
    """A tracker that raises on some frames (a bug hit by odd input)."""

    def __init__(self, inner, bad):
        self.inner, self.bad = inner, set(bad)

    def update(self, det, frame=None):
        if frame.index in self.bad:
            raise FloatingPointError(f"injected failure on frame {frame.index}")
        return self.inner.update(det, frame)


def test_exception_in_any_stage_skips_that_frame_and_the_loop_goes_on(tmp_path):
    cfg = sort_config()
    stages = make_stages(cfg)
    stages.tracker = FailsInStage(stages.tracker, bad=[4, 9, 10])
    pipe = Pipeline(cfg, stages, SyntheticSource(n=20), open_outputs(cfg.outputs, str(tmp_path), 25.0),
                    RunRequest("synthetic", str(tmp_path)))
    s = pipe.run()
    assert s["frame_errors"] == 3 and s["frames"] == 17
    import json

    frames = [json.loads(x)["frame"] for x in (tmp_path / "frames.jsonl").read_text().splitlines()]
    assert frames == [i for i in range(20) if i not in (4, 9, 10)]


# ---------------------------------------------------------------- a re-ID worker dies

C, GH, GW = 32, 8, 4
IMG = (480, 640, 3)


def _track(i, x, det):
    return Track(id=i, box=np.array([x, 100.0, x + 60.0, 340.0]), score=0.9, det_index=det)


def test_dead_scorer_means_degraded_and_no_reidentification_until_it_is_back():
    from edge_app.config import config_from_dict
    from edge_app.runtime.reid_workers import TargetReID

    cfg = config_from_dict({"reid": {"target": {"min_train_steps": 30, "min_positives": 2, "confirm_frames": 2,
                                                "plausibility": False, "calibration": False, "handover_s": 0.0,
                                                "link_s": 0.0, "lost_after_s": 0.0},
                                     "workers": {"max_train_hz": 2000.0, "train_steps_per_sample": 10,
                                                 "restart_backoff_s": 1.0},
                                     "model": {"d_model": 32}}})
    rng = np.random.default_rng(0)
    look = {k: rng.normal(0, 1, (C, GH, GW)) for k in ("target", "other")}
    app = lambda k: (look[k] + rng.normal(0, 0.05, look[k].shape)).astype(np.float32)  # noqa: E731
    reid = TargetReID(cfg, embedder=None, models_dir=None)
    k = [0]

    def step(tracks, kinds):
        k[0] += 1
        return reid.update(Frame(k[0], 0.2 * k[0], np.zeros(IMG, np.uint8)), tracks, np.stack([app(x) for x in kinds]))

    try:
        a, b = _track(1, 50, 0), _track(2, 300, 1)
        step([a, b], ["target", "other"])
        reid.select(1)
        end = time.monotonic() + 10
        while not reid.model_ready() and time.monotonic() < end:
            step([a, b], ["target", "other"])
            time.sleep(0.01)
        assert reid.model_ready()
        # the scorer dies (its next job raises), then the target leaves and its look-alike appears
        take = reid.score_jobs.take
        killed = {"n": 0}

        def dying_take(*args, **kw):
            if killed["n"] == 0:
                killed["n"] = 1
                raise RuntimeError("scorer killed (injected)")
            return take(*args, **kw)

        reid.score_jobs.take = dying_take
        assert _wait(lambda: not reid.scorer_worker.alive)
        twin = _track(7, 400, 0)
        degraded_states = []
        while not reid.scorer_worker.alive:
            st = step([twin], ["target"])
            if not reid.scorer_worker.alive:
                degraded_states.append((st.state, st.id, st.degraded))
            time.sleep(0.02)
        # while the scorer was down: lost, degraded, no id - never a guess
        assert degraded_states and all(s == ("lost", None, True) for s in degraded_states)
        assert reid.stats()["workers"]["reid-score"]["restarts"] == 1
        end = time.monotonic() + 10
        st = None
        while time.monotonic() < end:
            st = step([twin], ["target"])
            if st.state == "reidentified":
                break
            time.sleep(0.02)
        assert st.state == "reidentified" and st.id == 7 and not st.degraded    # back, and right
    finally:
        reid.close()


def _wait(cond, timeout=5.0):
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)
    return cond()
