"""What keeps the demo's loop at its rate on a small CPU, as behaviour: ONNX Runtime sessions
that do not spin and have their own thread counts, background threads (writers, re-ID workers)
run nicer than the loop, a smaller annotated video, and a writer that falls behind keeps every
frame when the loop may wait or counts and reports each frame it drops. No wall-clock rates."""
from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from edge_app.config import load_config
from edge_app.runtime.outputs import close_outputs, open_outputs
from edge_app.runtime.outputs.base import ThreadedOutput
from edge_app.runtime.outputs.video import VideoOutput
from edge_app.runtime.worker_threads import Worker, renice_thread
from video_read import read_video

linux_only = pytest.mark.skipif(not hasattr(os, "setpriority"), reason="thread nice is Linux's")


def _nice(tid: int) -> int:
    return os.getpriority(os.PRIO_PROCESS, tid)


def _record(i):
    return {"schema": 1, "frame": i, "t": i * 0.2, "crowded": False, "groups": [], "target": None,
            "persons": [{"id": 1, "box": [20.0, 10.0, 60.0, 100.0], "score": 0.9, "keypoints": None,
                         "group": None}], "timing_ms": {}}


def _image(i=0):
    img = np.full((120, 160, 3), 40, np.uint8)
    img[:, : 40 + i] = (30, 90, 160)
    return img


# ------------------------------------------------------------------------ thread priorities


@linux_only
def test_a_worker_runs_nicer_than_the_loop_and_again_after_a_restart():
    base = _nice(threading.get_native_id())
    w = Worker("t-nice", lambda stop: stop.wait(10.0), backoff_s=0.0, nice=5)
    w.start()
    try:
        assert _nice(w.thread.native_id) == min(19, base + 5)
        assert _nice(threading.get_native_id()) == base          # the caller (the loop) is unchanged
    finally:
        w.stop.set()
        w.thread.join(2.0)
    w.stop.clear()
    w.start()                                                  # what supervise() does after a death
    try:
        assert _nice(w.thread.native_id) == min(19, base + 5)
    finally:
        w.stop.set()
        w.thread.join(2.0)


@linux_only
def test_open_outputs_renices_every_writer_by_runtime_background_nice(tmp_path):
    cfg = load_config(overrides={"runtime": {"background_nice": 7}})
    base = _nice(threading.get_native_id())
    outs = open_outputs(cfg.outputs, str(tmp_path), 5.0, save_video=True, runtime=cfg.runtime)
    try:
        assert {o.name for o in outs} == {"jsonl", "video"}
        assert all(_nice(o._thread.native_id) == min(19, base + 7) for o in outs)
    finally:
        close_outputs(outs, 5.0)
    plain = open_outputs(cfg.outputs, str(tmp_path / "b"), 5.0, runtime=load_config().runtime)
    try:
        assert all(_nice(o._thread.native_id) == base for o in plain)
    finally:
        close_outputs(plain, 5.0)


def test_renice_of_an_ended_thread_changes_nothing_and_says_so():
    t = threading.Thread(target=lambda: None)
    t.start()
    t.join()
    assert renice_thread(t, 5) is False
    assert renice_thread(None, 0) is True                      # nothing asked, nothing to do


# ------------------------------------------------------------------------ the video writer


def test_video_scale_writes_a_smaller_video_with_every_frame(tmp_path):
    path = tmp_path / "annotated.webm"
    v = VideoOutput(path, fps=5.0, codec="vp8", scale=0.5)
    for i in range(8):
        assert v.submit(_record(i), _image(i), wait_s=5.0)
    assert v.close()
    frames = read_video(path)[0]
    assert len(frames) == 8 and frames[0].shape == (60, 80, 3)
    assert v.stats()["dropped"] == 0 and v.stats()["written"] == 8


class SlowVideo(VideoOutput):
    """A VP8 writer whose every frame takes ``delay`` s longer, like a loaded encoder."""

    delay = 0.03

    def _write(self, record, image):
        time.sleep(self.delay)
        super()._write(record, image)


def test_a_writer_behind_the_loop_keeps_every_frame_when_the_loop_may_wait(tmp_path):
    """Files read in order (the demo): a full queue makes the loop wait, never drop."""
    path = tmp_path / "annotated.webm"
    v = SlowVideo(path, fps=5.0, codec="vp8", queue_size=2)
    accepted = [v.submit(_record(i), _image(i), wait_s=5.0) for i in range(12)]
    stats = close_outputs([v], 10.0)["video"]
    assert all(accepted)
    assert stats == dict(stats, written=12, dropped=0, errors=0, closed_cleanly=True)
    assert len(read_video(path)[0]) == 12


class Gated(ThreadedOutput):
    name = "gated"

    def __init__(self, path):
        self.path = path
        self.gate = threading.Event()
        self.seen = []
        super().__init__(queue_size=3)

    def _write(self, record, image):
        self.gate.wait(5.0)
        self.seen.append(record["frame"])


def test_frames_a_live_loop_drops_are_counted_and_reported_in_one_line(tmp_path, caplog):
    """Realtime never waits for a writer: what does not fit is dropped, counted in the
    stats (timing.json's outputs) and named in one warning at close."""
    g = Gated(tmp_path / "annotated.webm")
    accepted = [g.submit(_record(i), wait_s=0.0) for i in range(10)]
    g.gate.set()
    with caplog.at_level(logging.WARNING, logger="edge_app.runtime.outputs"):
        stats = close_outputs([g], 5.0)["gated"]
    n_dropped = accepted.count(False)
    assert n_dropped >= 6 and stats["dropped"] == n_dropped
    assert stats["written"] == len(g.seen) == 10 - n_dropped
    assert g.seen == sorted(g.seen)                             # what was kept is in order
    lines = [r.getMessage() for r in caplog.records if "dropped" in r.getMessage()]
    assert lines == [f"gated ({tmp_path / 'annotated.webm'}): {n_dropped} of 10 frames dropped "
                     "(its queue was full: the writer fell behind)"]


class Slow(ThreadedOutput):
    name = "slow"

    def __init__(self, delay, path):
        self.delay, self.path = delay, path
        self.gate = threading.Event()
        self.seen = []
        super().__init__(queue_size=64)

    def _write(self, record, image):
        self.gate.wait(30.0)
        time.sleep(self.delay)
        self.seen.append(record["frame"])


def test_close_waits_for_a_slow_writer_that_makes_progress(tmp_path):
    """A starved encoder (niced, busy CPU) takes longer than the close timeout in all, but
    writes a frame every few tens of ms: close waits for it; nothing is left unwritten."""
    s = Slow(0.04, tmp_path / "x")
    for i in range(20):
        s.submit(_record(i), wait_s=1.0)
    s.gate.set()
    stats = close_outputs([s], 0.3)["slow"]                  # 20 x 40 ms > 0.3 s
    assert stats == dict(stats, written=20, dropped=0, unwritten=0, closed_cleanly=True)
    assert s.seen == list(range(20))


def test_a_writer_that_stops_making_progress_is_given_up_and_its_frames_reported(tmp_path, caplog):
    s = Slow(0.0, tmp_path / "annotated.webm")               # the gate stays shut: no progress
    for i in range(5):
        s.submit(_record(i), wait_s=1.0)
    with caplog.at_level(logging.WARNING, logger="edge_app.runtime.outputs"):
        stats = close_outputs([s], 0.3)["slow"]
    s.gate.set()
    assert not stats["closed_cleanly"] and stats["written"] == 0 and stats["unwritten"] >= 4
    assert [r.getMessage() for r in caplog.records] == [
        f"slow ({tmp_path / 'annotated.webm'}): closing gave up (the writer made no progress for 0.3 s); "
        f"{stats['unwritten']} queued frames not written"]


# ------------------------------------------------------------------------ ONNX Runtime sessions


@pytest.mark.integration
def test_sessions_follow_the_spinning_and_per_model_thread_keys(models_dir, cfg):
    from edge_app.inference.embedder import Embedder
    from edge_app.inference.pose import PoseDetector

    inf = replace(cfg.inference, providers=["cpu"], allow_spinning=False, intra_op_threads=2)
    emb = Embedder(models_dir, replace(cfg.embedder, intra_op_threads=1), inf)
    det = PoseDetector(models_dir, cfg.detector, inf)
    e_opts = emb.session.session.get_session_options()
    d_opts = det.session.session.get_session_options()
    assert e_opts.intra_op_num_threads == 1 and d_opts.intra_op_num_threads == 2
    for o in (e_opts, d_opts):
        assert o.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    spinning = Embedder(models_dir, cfg.embedder, replace(inf, allow_spinning=True))
    opts = spinning.session.session.get_session_options()
    assert opts.intra_op_num_threads == 2
    with pytest.raises(Exception):   # not set: onnxruntime's default (spinning)
        opts.get_session_config_entry("session.intra_op.allow_spinning")
    # the same descriptors either way: the keys change scheduling, not results
    img = np.random.default_rng(0).integers(0, 255, (240, 320, 3), np.uint8)
    boxes = np.array([[10, 10, 90, 200], [100, 20, 200, 230]], np.float32)
    np.testing.assert_allclose(emb.embed(img, boxes)[0], spinning.embed(img, boxes)[0], atol=1e-5)
