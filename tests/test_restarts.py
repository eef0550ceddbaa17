"""Restarts keep what was written; a camera missing at boot is waited for in the process;
config errors exit 78 (EX_CONFIG) at once."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from edge_app.runtime.outputs.jsonl import JsonlOutput
from edge_app.runtime.outputs.mcap_results import McapResults, read_results
from edge_app.runtime.run_dirs import apply_retention, start_run_dir
from runtime_fakes import SyntheticSource, make_stages, sort_config

ROOT = Path(__file__).resolve().parents[1]


def _rec(i):
    return {"frame": i, "t": i * 0.2, "persons": [], "groups": [],
            "target": {"id": None, "state": "none", "score": None, "xyz_map": None, "velocity_map": None}}


def test_outputs_are_never_truncated_on_start_and_rotation_never_overwrites(tmp_path):
    path = tmp_path / "frames.jsonl"
    for start in range(2):                        # two starts over the same file: appended
        out = JsonlOutput(path, flush_every_s=0.0)
        for i in range(5):
            out.submit(_rec(start * 5 + i))
        out.close()
    assert [json.loads(x)["frame"] for x in path.read_text().splitlines()] == list(range(10))
    out = JsonlOutput(path, flush_every_s=0.0, max_bytes=600)   # rotate every few lines
    for i in range(10, 40):
        out.submit(_rec(i))
    out.close()
    rotated = sorted(tmp_path.glob("frames.jsonl.*"), key=lambda p: int(p.suffix[1:]))
    assert len(rotated) >= 3 and out.rotations == len(rotated)
    frames = [json.loads(x)["frame"] for p in rotated + [path] for x in p.read_text().splitlines()]
    assert frames == list(range(40))             # every line of every start and rotation kept
    mcap = tmp_path / "results.mcap"
    for start in range(3):
        m = McapResults(mcap, flush_every_s=0.0)
        for i in range(3):
            m.submit(_rec(start * 3 + i))
        m.close()
    kept = [read_results(tmp_path / f"results.mcap.{n}") for n in (1, 2)] + [read_results(mcap)]
    assert [[r["frame"] for r in k] for k in kept] == [[0, 1, 2], [3, 4, 5], [6, 7, 8]]


def test_run_dirs_are_numbered_linked_and_retention_removes_the_oldest_first(tmp_path):
    clock = [1_700_000_000.0]
    runs = []
    for _ in range(4):
        runs.append(start_run_dir(tmp_path, clock=lambda: clock[0]))
        (runs[-1].path / "frames.jsonl").write_bytes(b"x" * 1000)
        clock[0] += 3600
    assert [r.seq for r in runs] == [1, 2, 3, 4] and runs[0].previous is None
    assert (tmp_path / "latest").resolve() == runs[-1].path.resolve()
    meta = json.loads((runs[1].path / "run.json").read_text())   # run 1 never said it ended
    assert meta["previous"] == runs[0].path.name and meta["previous_ended"] == "crashed"
    assert meta["target_reset_by_restart"] is True
    (runs[-1].path / "frames.jsonl.1").write_bytes(b"y" * 1000)
    removed = apply_retention(tmp_path, runs[-1].path, max_bytes=2500, max_age_s=0)
    assert removed == [runs[0].path, runs[1].path, runs[2].path]   # oldest runs first; current kept
    assert (runs[-1].path / "frames.jsonl").exists() and (runs[-1].path / "frames.jsonl.1").exists()
    apply_retention(tmp_path, runs[-1].path, max_bytes=1500, max_age_s=0)
    assert not (runs[-1].path / "frames.jsonl.1").exists() and (runs[-1].path / "frames.jsonl").exists()
    old = start_run_dir(tmp_path, clock=lambda: clock[0])
    os.utime(old.path, (clock[0] - 30 * 86400,) * 2)
    assert apply_retention(tmp_path, runs[-1].path, 0, 14 * 86400.0) == [old.path]


def test_run_refuses_an_out_dir_with_results_unless_forced(tmp_path, capsys):
    from edge_app.cli import main

    (tmp_path / "frames.jsonl").write_text("{}\n")
    assert main(["run", "--out", str(tmp_path), "--source", str(tmp_path / "none.avi")]) == 2
    assert "already holds results (frames.jsonl)" in capsys.readouterr().err
    assert (tmp_path / "frames.jsonl").read_text() == "{}\n"


def test_config_errors_exit_78_at_once(tmp_path, capsys):
    from edge_app.cli import main

    bad = tmp_path / "bad.yaml"
    bad.write_text("runtime: {rate_hz: fast}\n")
    assert main(["serve", "--config", str(bad)]) == 78
    assert "runtime.rate_hz" in capsys.readouterr().err
    empty = tmp_path / "empty.yaml"
    empty.write_text(yaml.safe_dump({"source": {"uri": ""}, "outputs": {"dir": str(tmp_path / "s")}}))
    assert main(["serve", "--config", str(empty)]) == 78
    wide = tmp_path / "wide.yaml"
    wide.write_text(yaml.safe_dump({"source": {"uri": "camera:0"}, "outputs": {"zmq": True, "zmq_endpoint":
                                                                                  "tcp://*:5560"}}))
    assert main(["serve", "--config", str(wide)]) == 78
    assert not (tmp_path / "s").exists()         # failed before any output was opened


class LateCamera:
    """A camera that enumerates when the injected clock passes ``at`` (opening fails before)."""

    def __init__(self, clock, at):
        self.clock, self.at, self.opens = clock, at, 0

    def open(self):
        self.opens += 1
        if self.clock() < self.at:
            from edge_app.sources import SourceError

            raise SourceError("camera:0: cannot open (no such device yet)")
        return SyntheticSource(fps=40.0, live=True)


def test_a_camera_that_appears_after_start_is_used_without_a_restart(tmp_path):
    from edge_app.runtime.late_source import PendingSource
    from edge_app.runtime.pipeline import Pipeline, RunRequest
    from test_service import NotifySocket
    from edge_app.runtime.service import SystemdNotifier

    now = [0.0]
    cam = LateCamera(lambda: now[0], at=3.0)
    with pytest.raises(Exception):
        cam.open()
    src = PendingSource("camera:0", cam.open, OSError("no such device"))
    cfg = sort_config(runtime={"rate_hz": 20.0, "realtime": "auto", "reconnect_backoff_s": 0.01,
                               "reconnect_max_backoff_s": 0.05, "status_every_s": 0.1,
                               "control_snapshot_every_s": 0.05})
    ns = NotifySocket(str(tmp_path / "notify.sock"))
    pipe = Pipeline(cfg, make_stages(cfg), src, [], RunRequest("camera:0"), SystemdNotifier(ns.address))
    stop = threading.Event()
    th = threading.Thread(target=pipe.run, args=(stop,))
    th.start()
    try:
        assert ns.wait_for("READY=1", timeout=10)               # ready although the camera is not
        assert ns.wait_for("NOT THERE YET", timeout=5)
        end = time.monotonic() + 10                              # liveness only: it keeps trying
        while cam.opens < 3 and time.monotonic() < end:
            time.sleep(0.02)
        assert pipe.timing.frames == 0 and cam.opens >= 3 and pipe.status()["source_pending"]
        now[0] = 3.5                                             # the camera enumerates
        end = time.monotonic() + 10
        while pipe.timing.frames < 10 and time.monotonic() < end:
            time.sleep(0.02)
        assert pipe.timing.frames >= 10 and not pipe.status()["source_pending"]
        assert th.is_alive()                                    # the same run: no restart
    finally:
        stop.set()
        th.join(10)
        ns.close()


def test_serve_waits_for_a_missing_camera_instead_of_failing(monkeypatch):
    from edge_app.runtime import pipeline as pl
    from edge_app.runtime.late_source import PendingSource
    from edge_app.sources import SourceError

    def missing(uri, settings=None):
        raise SourceError(f"{uri}: cannot open")

    monkeypatch.setattr("edge_app.sources.open_source", missing)
    cfg = sort_config()
    req = pl.RunRequest("camera:0", wait_for_source=True)
    pipe = pl.Pipeline.from_config(cfg, req, stages=make_stages(cfg))
    try:
        assert isinstance(pipe.source, PendingSource) and pipe.realtime and pipe.source.pending
    finally:
        pipe._shutdown()
    with pytest.raises(SourceError):                             # `run` still fails at once
        pl.Pipeline.from_config(cfg, pl.RunRequest("camera:0"), stages=make_stages(cfg))


def _serve(cfg_path, env):
    code = ("import sys, logging; logging.basicConfig(level=logging.INFO);"
            "from edge_app.config import load_config; from edge_app.runtime.service import serve;"
            f"sys.exit(serve(load_config({str(cfg_path)!r}), 'config.yaml'))")
    return subprocess.Popen([sys.executable, "-c", code], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _lines(path):
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def _wait(cond, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.1)
    return False


def test_double_start_after_sigkill_keeps_the_first_run_and_says_the_target_was_reset(tmp_path, vtest,
                                                                                         models_dir):
    from edge_app.runtime.control import control_request

    state, rundir = tmp_path / "state", tmp_path / "run"
    rundir.mkdir(mode=0o750)
    cfg = {"source": {"uri": str(vtest), "loop": True}, "export": {"models_dir": str(models_dir)},
           "runtime": {"realtime": True, "control_snapshot_every_s": 0.1},
           "reid": {"enabled": False},
           "outputs": {"dir": str(state), "mcap": True, "flush_every_s": 0.2}}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    env = dict(os.environ, RUNTIME_DIRECTORY=str(rundir))
    ep = f"ipc://{rundir}/control.sock"                          # the default endpoint, expanded
    first = _serve(tmp_path / "config.yaml", env)
    try:
        jsonl1 = lambda: state / "latest" / "frames.jsonl"  # noqa: E731
        assert _wait(lambda: any(r["persons"] for r in _lines(jsonl1())), 90), "first start never ran"
        run1 = (state / "latest").resolve()
        chosen = []

        def choose():   # a person tracked right now (ids come and go on vtest)
            ids = control_request(ep, "status")["status"]["person_ids"]
            if ids and control_request(ep, "set_target", id=ids[0])["ok"]:
                chosen.append(ids[0])
            return bool(chosen)

        assert _wait(choose, 60)
        chosen_seen = lambda: any(r["target"]["state"] != "none" for r in _lines(jsonl1()))  # noqa: E731
        assert _wait(chosen_seen, 20)           # tracking (or lost: sort ids come and go on vtest)
        time.sleep(0.5)
        first.send_signal(signal.SIGKILL)
        first.wait(10)
    finally:
        if first.poll() is None:
            first.kill()
    before = (run1 / "frames.jsonl").read_bytes()
    kept = _lines(run1 / "frames.jsonl")
    assert kept and any(r["target"]["state"] != "none" for r in kept)
    second = _serve(tmp_path / "config.yaml", env)
    try:
        assert _wait(lambda: (state / "latest").resolve() != run1 and len(_lines(state / "latest" / "frames.jsonl")) >= 5, 90)
        second.send_signal(signal.SIGTERM)
        out, _ = second.communicate(timeout=30)
    finally:
        if second.poll() is None:
            second.kill()
    assert second.returncode == 0, out
    run2 = (state / "latest").resolve()
    assert (run1 / "frames.jsonl").read_bytes() == before          # the first run's lines intact
    assert read_results(run1 / "results.mcap", partial=True)         # its MCAP readable to its last chunk
    meta = json.loads((run2 / "run.json").read_text())
    assert meta["previous"] == run1.name and meta["previous_ended"] == "crashed"
    assert meta["target_reset_by_restart"] is True
    recs = _lines(run2 / "frames.jsonl")
    assert recs and all(r["target"]["reset_by_restart"] and r["target"]["state"] == "none" for r in recs)
    assert not any(r["target"]["reset_by_restart"] for r in kept)
    assert "was reset by this restart" in out
