"""Reliability of the input side: the fault-injecting source (sources/faulty.py), the frame
check (sources/frame_check.py), and the loop meeting every source fault: a camera that
disconnects and returns, corrupt / black / wrong-size / wrong-dtype frames, out-of-order
and repeated timestamps, missing / misaligned / NaN / inf / zero depth, looping files."""
import json
import threading
from pathlib import Path

import numpy as np
import pytest

from edge_app.runtime.outputs import open_outputs
from edge_app.runtime.pipeline import Pipeline, RunRequest
from edge_app.sources.base import SourceError
from edge_app.sources.faulty import FAULT_KINDS, Fault, FaultySource
from edge_app.sources.frame_check import FrameCheck
from edge_app.types import Frame, Intrinsics
from runtime_fakes import H, W, SyntheticSource, make_stages, sort_config
from virtual_clock import VirtualClock


def _lines(path):
    return [json.loads(x) for x in Path(path).read_text().splitlines()]


def _frames(src, n):
    out = []
    for _ in range(n):
        out.append(src.read())
    return out


# ---------------------------------------------------------------- the wrapper itself

def test_every_frame_fault_does_what_it_says():
    faults = [Fault(k, at=i) for i, k in enumerate(
        ["corrupt", "black", "no_image", "wrong_size", "wrong_dtype", "gray"])]
    got = _frames(FaultySource(SyntheticSource(n=10), faults, seed=1), 7)
    clean = SyntheticSource(n=10).read().bgr
    assert got[0].bgr.shape == clean.shape and (got[0].bgr != clean).any()   # torn: random rows
    assert not got[1].bgr.any()
    assert got[2].bgr is None
    assert got[3].bgr.shape == (H // 2, W // 2, 3)
    assert got[4].bgr.dtype == np.float32 and got[4].bgr.max() <= 1.0
    assert got[5].bgr.shape == (H, W)
    assert got[6].bgr.shape == (H, W, 3) and got[6].bgr.dtype == np.uint8     # clean again


def test_faults_are_seeded_and_repeatable():
    a = _frames(FaultySource(SyntheticSource(n=5), [Fault("corrupt", every=1)], seed=7), 4)
    b = _frames(FaultySource(SyntheticSource(n=5), [Fault("corrupt", every=1)], seed=7), 4)
    c = _frames(FaultySource(SyntheticSource(n=5), [Fault("corrupt", every=1)], seed=8), 4)
    assert all(np.array_equal(x.bgr, y.bgr) for x, y in zip(a, b))
    assert any(not np.array_equal(x.bgr, y.bgr) for x, y in zip(a, c))


def test_order_faults_swap_and_repeat_frames():
    src = FaultySource(SyntheticSource(n=10), [Fault("out_of_order", at=2), Fault("repeat_timestamp", at=6)])
    got = _frames(src, 9)
    assert [f.index for f in got] == [0, 1, 3, 2, 4, 5, 5, 6, 7]
    assert got[2].t > got[3].t and got[6].t == got[5].t
    assert src.injected == {"out_of_order": 1, "repeat_timestamp": 1}


def test_depth_faults_and_synthetic_depth():
    kinds = ["depth_missing", "depth_misaligned", "depth_nan", "depth_inf", "depth_zero"]
    src = FaultySource(SyntheticSource(n=10), [Fault(k, at=i) for i, k in enumerate(kinds)], base_depth_m=2.0)
    got = _frames(src, 6)
    assert got[0].depth is None
    assert got[1].depth.shape[0] == H and got[1].depth.shape[1] != W
    assert np.isnan(got[2].depth).all() and np.isposinf(got[3].depth).all() and not got[4].depth.any()
    assert got[5].depth.shape == (H, W) and abs(float(np.median(got[5].depth)) - 2.0) < 0.05
    assert got[5].intrinsics == Intrinsics(W, W, W / 2, H / 2, W, H)


def test_disconnect_fails_reads_until_reopen_after_the_outage():
    clock = [0.0]
    src = FaultySource(SyntheticSource(n=50), [Fault("disconnect", at=3, duration_s=2.0)],
                       clock=lambda: clock[0])
    assert [f.index for f in _frames(src, 3)] == [0, 1, 2]
    with pytest.raises(SourceError, match="disconnected"):
        src.read()
    with pytest.raises(SourceError, match="still disconnected"):
        src.reopen()
    clock[0] = 2.5
    src.reopen()
    assert src.read().index == 3 and src.injected["disconnect"] == 1


def test_a_fault_needs_a_known_kind_and_a_schedule():
    with pytest.raises(ValueError, match="not one of"):
        Fault("gremlins", at=1)
    with pytest.raises(ValueError, match="give at, every"):
        Fault("black")
    assert len(FAULT_KINDS) == 14


# ---------------------------------------------------------------- the frame check

def _frame(i, t, shape=(H, W, 3), dtype=np.uint8, depth=None, intr=None):
    return Frame(index=i, t=t, bgr=np.zeros(shape, dtype), depth=depth, intrinsics=intr)


def test_frame_check_rejects_and_names_each_problem():
    fc = FrameCheck(adopt_size_after=3)
    assert fc.admit(_frame(0, 0.0)) is None
    assert "dtype float32" in fc.admit(_frame(1, 0.1, dtype=np.float32))
    assert "shape" in fc.admit(_frame(2, 0.2, shape=(H, W)))
    assert "wrong size" in fc.admit(_frame(3, 0.3, shape=(H // 2, W // 2, 3)))
    assert "repeated timestamp" in fc.admit(_frame(4, 0.0))
    assert "out of order" in fc.admit(_frame(5, -0.1))
    assert "bad timestamp" in fc.admit(_frame(6, float("nan")))
    assert fc.admit(_frame(7, 0.4)) is None
    assert fc.stats()["rejected"] == {"dtype float32, expected uint8": 1, "shape (120, 160), expected HxWx3": 1,
                                      "wrong size": 1, "repeated timestamp": 1, "out of order": 1,
                                      "bad timestamp": 1}


def test_frame_check_adopts_a_steady_new_size_and_resets_on_reconnect():
    fc = FrameCheck(adopt_size_after=3)
    assert fc.admit(_frame(0, 0.0)) is None
    small = (H // 2, W // 2, 3)
    assert fc.admit(_frame(1, 0.1, shape=small)) and fc.admit(_frame(2, 0.2, shape=small))
    assert fc.admit(_frame(3, 0.3, shape=small)) is None          # third in a row: a real mode change
    fc.reset()
    assert fc.admit(_frame(4, 0.0)) is None                       # a new stream: any clock, any size


def test_frame_check_drops_bad_depth_but_keeps_the_frame():
    K = Intrinsics(100.0, 100.0, W / 2, H / 2, W, H)
    fc = FrameCheck()
    f = _frame(0, 0.0, depth=np.ones((H, W // 3), np.float32), intr=K)
    assert fc.admit(f) is None and f.depth is None
    f = _frame(1, 0.1, depth=np.ones((H, W), np.uint16), intr=K)
    assert fc.admit(f) is None and f.depth is None
    f = _frame(2, 0.2, depth=np.ones((H, W), np.float32), intr=Intrinsics(1, 1, 1, 1, 640, 480))
    assert fc.admit(f) is None and f.depth is None and f.intrinsics is None
    f = _frame(3, 0.3, depth=np.full((H // 2, W // 2), np.nan, np.float32), intr=K)  # half-res, NaN: kept
    assert fc.admit(f) is None and f.depth is not None
    assert fc.depth_dropped == {"depth misaligned": 1, "depth not a float image": 1, "intrinsics mismatch": 1}


# ---------------------------------------------------------------- the loop meets the faults

class DepthSource(SyntheticSource):
    """The synthetic people with a 3 m depth plane and intrinsics (positions are computed)."""

    def read(self):
        f = super().read()
        if f is not None:
            f.depth = np.full((H, W), 3.0, np.float32)
            f.intrinsics = Intrinsics(150.0, 150.0, W / 2, H / 2, W, H)
        return f


def _positions_stage(stages):
    from edge_app.tracking.positions import person_xyz

    stages.positions = lambda det, d, K: person_xyz(det.boxes, det.keypoints, d, K, scores=det.scores)
    return stages


def test_ordered_run_through_every_frame_and_depth_fault(tmp_path):
    """Each fault twice; the loop never fails, rejects exactly the bad frames, keeps the rest."""
    kinds = ["corrupt", "black", "no_image", "wrong_size", "wrong_dtype", "gray", "out_of_order",
             "repeat_timestamp", "depth_missing", "depth_misaligned", "depth_nan", "depth_inf", "depth_zero"]
    faults = [Fault(k, at=3 + 3 * i, count=1) for i, k in enumerate(kinds)]
    src = FaultySource(DepthSource(n=60), faults, seed=3)
    cfg = sort_config(outputs={"mcap": True})
    stages = _positions_stage(make_stages(cfg))
    pipe = Pipeline(cfg, stages, src, open_outputs(cfg.outputs, str(tmp_path), 25.0),
                    RunRequest("faulty", str(tmp_path)))
    s = pipe.run()
    assert s["frame_errors"] == 0
    assert s["rejected_frames"] == {"no image data": 1, "wrong size": 1, "dtype float32, expected uint8": 1,
                                    "shape (120, 160), expected HxWx3": 1, "out of order": 1,
                                    "repeated timestamp": 1}
    assert s["depth_dropped"] == {"depth misaligned": 1}
    recs = _lines(tmp_path / "frames.jsonl")
    assert len(recs) == s["frames"] == 60 - 6 + 1      # 6 rejected; the repeat was one extra read
    ts = [r["t"] for r in recs]
    assert ts == sorted(ts) and len(set(ts)) == len(ts)   # what is published is in time order
    xyz = {r["frame"]: [p["xyz"] for p in r["persons"]] for r in recs}
    # depth faults: NaN/inf/0/missing/misaligned give unknown positions, never made-up ones
    bad_depth = [f for f in xyz if f in (27, 30, 33, 36, 39)]
    assert bad_depth and all(all(v is None for v in xyz[f]) for f in bad_depth)
    good = [v for f, vs in xyz.items() if f not in bad_depth for v in vs if v is not None]
    assert good and all(abs(v[2] - 3.0) < 1e-6 for v in good)
    # the black and torn frames went through detection; the tracker kept its two ids
    assert {p["id"] for p in recs[-1]["persons"]} <= {1, 2, 3, 4}


def _camera(vc, fps, fault):
    return FaultySource(SyntheticSource(fps=fps, live=True, clock=vc), [fault], clock=vc.monotonic)


def test_camera_disconnect_reports_source_lost_then_resumes():
    """On virtual time (tests/virtual_clock.py): the real grabber thread reconnects with its
    back-off while a watcher samples the loop's status every 50 ms."""
    cfg = sort_config(runtime={"rate_hz": 20.0, "realtime": True, "reconnect_backoff_s": 0.05,
                               "reconnect_max_backoff_s": 0.2, "status_every_s": 0.1})
    vc = VirtualClock()
    src = _camera(vc, 40.0, Fault("disconnect", at=20, duration_s=0.8))
    pipe = Pipeline(cfg, make_stages(cfg), src, [], RunRequest("camera"), clock=vc.clock())
    stop = threading.Event()
    seen = []

    def watch():
        lost_at_frames = None
        while not stop.is_set():
            vc.sleep(0.05)
            st = pipe.status()
            seen.append(dict(st, text=pipe._status_text(), frames=pipe.timing.frames))
            if st["source_lost"] and lost_at_frames is None:
                lost_at_frames = pipe.timing.frames
            if lost_at_frames is not None and pipe.timing.frames >= lost_at_frames + 10:
                stop.set()                                   # frames flow again: end the run

    def body():
        vc.thread(watch, "watcher").start()
        return pipe.run(stop)
    s = vc.call(body)
    lost = [x for x in seen if x["source_lost"]]
    assert lost and all("disconnected" in x["source_error"] and "SOURCE LOST" in x["text"] for x in lost)
    frames_when_lost = lost[1]["frames"]
    assert {x["frames"] for x in lost[1:]} == {frames_when_lost}   # past the one pending: no frame while gone
    after = seen[seen.index(lost[-1]) + 1:]
    assert after and not any(x["source_lost"] for x in after) and after[-1]["running"]
    assert after[-1]["source_reconnects"] == 1 and after[-1]["frames"] >= lost[0]["frames"] + 10   # frames flow again
    # unplugged for 0.8 s; reopened after 0.05, 0.1, 0.2, 0.2, 0.2, 0.2 s: back on the sixth try
    assert s["source_reconnects"] == 1 and src.reopen_attempts == 6
    assert s["source_lost_s"] == pytest.approx(0.95, abs=1e-3)


def test_reconnect_gives_up_after_max_attempts_and_the_run_ends():
    cfg = sort_config(runtime={"rate_hz": 20.0, "realtime": True, "reconnect_backoff_s": 0.02,
                               "reconnect_max_attempts": 3})
    vc = VirtualClock()
    src = _camera(vc, 40.0, Fault("disconnect", at=5, duration_s=60.0))
    s = vc.call(Pipeline(cfg, make_stages(cfg), src, [], RunRequest("camera"), clock=vc.clock()).run)
    assert src.reopen_attempts == 3 and "still disconnected" in s["source_error"]
    # lost at the 6th read (0.15 s), tries after 0.02, 0.04 and 0.08 s, then the run ends
    assert vc.t == pytest.approx(0.15 + 0.14, abs=0.03)


def test_reconnect_backoff_doubles_up_to_its_bound():
    from edge_app.runtime.grabber import LatestFrameGrabber, ReconnectPolicy

    vc = VirtualClock()
    src = _camera(vc, 100.0, Fault("disconnect", at=1, duration_s=0.75))
    times = []
    real_reopen = src.reopen

    def timed_reopen():
        times.append(vc.monotonic())
        real_reopen()

    src.reopen = timed_reopen

    def body():
        g = LatestFrameGrabber(src, reconnect=ReconnectPolicy(0.05, 0.2, 0), clock=vc.clock()).start()
        while g.reconnects == 0:
            vc.sleep(0.01)
        g.close()
        return g
    g = vc.call(body)
    assert g.reconnects == 1
    assert np.diff(times) == pytest.approx([0.1, 0.2, 0.2, 0.2], abs=1e-9)   # 0.05, doubled, bounded


def test_looping_file_sources_keep_time_and_frame_numbers_increasing(tmp_path, vtest):
    from edge_app.sources.recording import FrameRecorder, RecordingSource
    from edge_app.sources.settings import SourceSettings
    from edge_app.sources.video import VideoSource

    path = tmp_path / "rec.mcap"
    with FrameRecorder(path) as rec:
        for i in range(4):
            rec.write(Frame(index=i, t=0.1 * i, bgr=np.full((32, 32, 3), 10 * i, np.uint8)))
    src = RecordingSource(str(path), SourceSettings(loop=True))
    got = _frames(src, 10)
    assert [f.index for f in got] == list(range(10))
    assert np.allclose([f.t for f in got], [0.1 * i for i in range(10)])
    src.close()
    import cv2

    vs = VideoSource(str(vtest), SourceSettings(loop=True))
    vs.read()                                    # a first pass has begun (loop needs one frame)
    vs.cap.set(cv2.CAP_PROP_POS_FRAMES, vs.frame_count - 2)   # jump near the end
    vs._index = vs.frame_count - 2
    ts = [vs.read().t for _ in range(5)]
    vs.close()
    assert all(b > a for a, b in zip(ts, ts[1:])), ts
