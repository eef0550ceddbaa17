"""Reliability of the output side: a consumer that vanishes, a disk that fills up (a real
kernel write failure via RLIMIT_FSIZE in a child process), a file removed under a running
recorder, and SIGKILL at arbitrary moments: frames.jsonl, results.mcap and the raw MCAP
recording stay readable up to their last flush (outputs.flush_every_s)."""
import json
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zmq

from edge_app.runtime.outputs.base import ThreadedOutput
from edge_app.runtime.outputs.jsonl import JsonlOutput
from edge_app.runtime.outputs.mcap_results import McapResults, read_results
from edge_app.runtime.outputs.zmq_pub import ZmqPublisher
from edge_app.runtime.pipeline import Pipeline, RunRequest
from runtime_fakes import SyntheticSource, make_stages, sort_config
from virtual_clock import VirtualClock

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent


def record(i):
    return {"schema": 1, "frame": i, "t": round(i * 0.2, 4), "persons": [], "groups": [], "crowded": False,
            "target": {"id": None, "state": "none", "score": None, "xyz_map": None, "velocity_map": None},
            "timing_ms": {"detect": 1.0}}


def _parse_all(path):
    """Every line of a jsonl file parsed (raises on the first broken one)."""
    return [json.loads(x) for x in Path(path).read_bytes().splitlines()]


def _wait(cond, timeout=3.0):
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)
    return cond()


# ---------------------------------------------------------------- consumer gone

def test_zmq_consumer_that_vanishes_mid_stream_costs_the_loop_nothing():
    pub = ZmqPublisher("tcp://127.0.0.1:*", topic="edge_app", hwm=5)
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.RCVTIMEO, 3000)
    sub.connect(pub.endpoint)
    time.sleep(0.3)
    pub.submit(record(0))
    assert json.loads(sub.recv_multipart()[1])["frame"] == 0
    sub.close(linger=0)          # the consumer is gone without a word
    for i in range(1, 101):          # at a camera's pace: nothing queues up, nothing is lost
        assert pub.submit(record(i))
        time.sleep(0.005)
    assert _wait(lambda: pub.written == 101)
    assert pub.errors == 0 and pub.dropped == 0 and pub.close()


class BrokenPipeOutput(ThreadedOutput):
    """A consumer whose pipe broke: every write raises."""

    name = "broken"
    wants_image = False

    def __init__(self):
        super().__init__(queue_size=4)

    def _write(self, record, image):
        raise BrokenPipeError(32, "Broken pipe")


def test_an_output_whose_consumer_is_gone_does_not_slow_the_loop(tmp_path):
    """The loop (and its grabber) on virtual time (tests/virtual_clock.py); the outputs' own
    threads are real."""
    cfg = sort_config(runtime={"rate_hz": 20.0, "realtime": True})
    broken = BrokenPipeOutput()
    jsonl = JsonlOutput(tmp_path / "frames.jsonl", flush_every_s=0.1)
    vc = VirtualClock()
    pipe = Pipeline(cfg, make_stages(cfg), SyntheticSource(fps=100.0, live=True, clock=vc), [broken, jsonl],
                    RunRequest("synthetic", str(tmp_path), max_seconds=1.5), clock=vc.clock())
    s = vc.call(pipe.run)
    assert s["frames"] == 30 and s["deadline_misses"] == 0
    assert s["achieved_hz"] == pytest.approx(20.0, rel=0.01)
    b = s["outputs"]["broken"]
    # every frame tried and failed, or dropped from its full queue: none written, none unaccounted
    assert b["written"] == 0 and b["errors"] >= 1 and b["errors"] + b["dropped"] == s["frames"]
    assert len(_parse_all(tmp_path / "frames.jsonl")) == s["frames"]       # the others lost nothing


# ---------------------------------------------------------------- file removed under the recorder

def test_jsonl_removed_while_running_is_created_again(tmp_path):
    path = tmp_path / "frames.jsonl"
    out = JsonlOutput(path, flush_every_s=0.05)
    for i in range(5):
        out.submit(record(i))
    assert _wait(lambda: path.exists() and len(path.read_bytes().splitlines()) == 5)
    path.unlink()
    for i in range(5, 10):
        out.submit(record(i))
    assert _wait(lambda: path.exists() and len(path.read_bytes().splitlines()) == 5)
    assert out.close()
    assert [r["frame"] for r in _parse_all(path)] == list(range(5, 10))
    assert out.reopened == 1 and out.errors == 0


def test_mcap_removed_while_running_starts_a_new_readable_file(tmp_path):
    path = tmp_path / "results.mcap"
    out = McapResults(path, flush_every_s=0.05)
    for i in range(5):
        out.submit(record(i))
    assert _wait(lambda: out.written == 5)
    time.sleep(0.15)
    path.unlink()
    assert _wait(lambda: out.stats()["reopened"] == 1)
    for i in range(5, 9):
        out.submit(record(i))
    assert out.close()
    assert [r["frame"] for r in read_results(path)] == [5, 6, 7, 8]   # a finished file, with index
    assert out.errors == 0


# ---------------------------------------------------------------- disk full (real EFBIG from the kernel)

DISK_FULL_CHILD = r"""
import json, os, resource, signal, sys, threading, time
sys.path.insert(0, sys.argv[2])
from runtime_fakes import SyntheticSource, make_stages, sort_config
from edge_app.runtime.outputs import open_outputs
from edge_app.runtime.pipeline import Pipeline, RunRequest

out = sys.argv[1]
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)      # a write past the limit then fails with EFBIG
cfg = sort_config(runtime={"rate_hz": 20.0, "realtime": True},
                  outputs={"mcap": True, "flush_every_s": 0.1, "mcap_chunk_kb": 4, "mcap_retry_s": 0.5})
pipe = Pipeline(cfg, make_stages(cfg), SyntheticSource(fps=100.0, live=True),
                open_outputs(cfg.outputs, out, 20.0, record_path=os.path.join(out, "raw.mcap")),
                RunRequest("synthetic", out, max_seconds=4.0))
soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
marks = {}

def disk():
    time.sleep(1.0)
    # the disk is full: the smaller file may grow a little, the larger one not at all
    size = min(os.path.getsize(os.path.join(out, f)) for f in ("frames.jsonl", "results.mcap", "raw.mcap"))
    resource.setrlimit(resource.RLIMIT_FSIZE, (size + 1000, hard))
    marks["full"] = pipe.last_result["frame"]
    time.sleep(1.5)
    marks["freed"] = pipe.last_result["frame"]
    resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))          # space again

threading.Thread(target=disk, daemon=True).start()
s = pipe.run()
print("RESULT " + json.dumps({"summary": s, "marks": marks}))
"""


@pytest.mark.realtime   # a real EFBIG in a child process: the outputs' threads retry on the real clock
def test_disk_full_keeps_the_rate_and_leaves_no_broken_line_or_chunk_and_recording_resumes(tmp_path):
    """The disk fills after 1 s and has room again 1.5 s later (a real EFBIG). jsonl keeps
    its complete lines and goes on; each MCAP (results, raw frames) is cut at its last
    chunk, kept as <stem>.cut1.mcap, and a new file takes the frames after the retry."""
    from edge_app.sources.recording import RecordingSource
    from edge_app.sources.settings import SourceSettings

    proc = subprocess.run([sys.executable, "-c", DISK_FULL_CHILD, str(tmp_path), str(TESTS)],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    line = next((x for x in proc.stdout.splitlines() if x.startswith("RESULT ")), None)
    assert line, proc.stdout[-2000:] + proc.stderr[-3000:]
    res = json.loads(line[len("RESULT "):])
    s, marks = res["summary"], res["marks"]
    assert s["achieved_hz"] == pytest.approx(20.0, rel=0.15)        # the loop kept its rate
    jl, mc = s["outputs"]["jsonl"], s["outputs"]["mcap"]
    assert jl["errors"] >= 1 and jl["lines_lost"] >= 1               # the failure was seen and counted
    assert "File too large" in mc["last_failure"] or "Errno 27" in mc["last_failure"]
    recs = _parse_all(tmp_path / "frames.jsonl")                     # every line whole
    frames = [r["frame"] for r in recs]
    assert frames == sorted(frames)
    assert any(f > marks["freed"] + 20 for f in frames)              # writing went on after the disk freed
    assert len(recs) + jl["lines_lost"] == s["frames"]               # every frame accounted for
    assert mc["failures"] >= 1 and mc["resumed"] >= 1 and mc["failed"] is None
    assert mc["cut_files"][0] == str(tmp_path / "results.cut1.mcap")
    cut = [r["frame"] for r in read_results(mc["cut_files"][0], partial=True)]  # to its last chunk
    after = [r["frame"] for r in read_results(tmp_path / "results.mcap")]   # finished, with index
    assert after == sorted(set(after)) and after[0] > cut[-1]
    seen = sorted(set(frames) | set(cut) | set(after))                # every frame any file holds
    assert cut and cut == seen[:len(cut)] and cut[-1] <= marks["full"]      # whole up to the failure
    # only frames of the failure lack from both files: the chunk that could not be written opens
    # the new file; frames still queued when the disk filled are refused until a retry succeeds
    missing = set(frames) - set(cut) - set(after)
    assert all(cut[-1] < f < marks["freed"] + 100 for f in missing)          # 100: 1 s of source
    assert mc["errors"] >= 1
    assert any(f > marks["freed"] + 20 for f in after) and after[-1] == frames[-1]
    raw = s["outputs"]["record"]                                      # the --record file too
    assert raw["failures"] >= 1 and raw["resumed"] >= 1 and raw["failed"] is None

    def replay(path):
        with RecordingSource(str(path), SourceSettings()) as src:
            return [f.index for f in iter(src.read, None)]
    raw_cut, raw_after = replay(raw["cut_files"][0]), replay(tmp_path / "raw.mcap")
    assert raw_cut == sorted(set(raw_cut)) and raw_cut[0] == frames[0] and raw_cut[-1] < marks["freed"]
    assert raw_after and raw_after[0] > raw_cut[-1] and any(f > marks["freed"] + 20 for f in raw_after)


# ---------------------------------------------------------------- SIGKILL at any moment

KILL_CHILD = r"""
import sys, threading
sys.path.insert(0, sys.argv[2])
from runtime_fakes import SyntheticSource, make_stages, sort_config
from edge_app.runtime.outputs import open_outputs
from edge_app.runtime.pipeline import Pipeline, RunRequest

out, flush = sys.argv[1], float(sys.argv[3])

class Progress:
    # what the loop has published, on stdout as it happens
    name, wants_image, lag = "progress", False, 0
    def submit(self, record, image=None, wait_s=0.0):
        print("F", record["frame"], flush=True)
    def close(self, timeout=0): return True
    def stats(self): return {}

cfg = sort_config(runtime={"rate_hz": 20.0, "realtime": True},
                  outputs={"mcap": True, "mcap_thumbnails": True, "flush_every_s": flush})
outs = open_outputs(cfg.outputs, out, 20.0, record_path=out + "/raw.mcap") + [Progress()]
Pipeline(cfg, make_stages(cfg), SyntheticSource(fps=60.0, live=True), outs, RunRequest("synthetic", out)).run()
"""


@pytest.mark.parametrize("seed", [1, 2])
def test_sigkill_loses_at_most_the_last_flush_period(tmp_path, seed):
    from edge_app.sources.recording import RecordingSource
    from edge_app.sources.settings import SourceSettings

    flush = 0.25
    proc = subprocess.Popen([sys.executable, "-c", KILL_CHILD, str(tmp_path), str(TESTS), str(flush)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=ROOT)
    published = []

    def reader():
        for ln in proc.stdout:
            if ln.startswith("F "):
                published.append(int(ln.split()[1]))

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    try:
        assert _wait(lambda: len(published) >= 10, timeout=30), "the child never ran"
        time.sleep(random.Random(seed).uniform(0.3, 1.5))               # an arbitrary moment
        last_seen = published[-1]
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        th.join(5)                                                      # every line it printed read
    finally:
        if proc.poll() is None:
            proc.kill()
    recs = _parse_all(tmp_path / "frames.jsonl")                       # no half line, ever
    frames = [r["frame"] for r in recs]
    assert frames == published[:len(frames)]                           # what was published, in order
    # at most one flush period (+ the output thread's wake-up, on a loaded machine) of the
    # 20 Hz loop's records lost
    max_lost = int(20 * (flush + 0.5))
    lost = lambda kept: published.index(last_seen) - published.index(kept[-1])  # noqa: E731
    assert frames and lost(frames) <= max_lost, (frames[-1], last_seen)
    mcap = [r["frame"] for r in read_results(tmp_path / "results.mcap", partial=True)]
    assert mcap == published[:len(mcap)] and lost(mcap) <= max_lost
    raw = RecordingSource(str(tmp_path / "raw.mcap"), SourceSettings())
    raw_frames = [f.index for f in raw]
    raw.close()
    assert raw_frames == published[:len(raw_frames)] and lost(raw_frames) <= max_lost
