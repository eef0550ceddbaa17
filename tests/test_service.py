"""systemd side: sd_notify on a real socket, the watchdog, SIGTERM, ``serve`` (runtime/service.py)."""
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest

from edge_app.runtime.pipeline import Pipeline, RunRequest
from edge_app.runtime.systemd import SystemdNotifier, Watchdog, watchdog_interval_s
from runtime_fakes import SyntheticSource, make_stages, sort_config
from virtual_clock import VirtualClock

ROOT = Path(__file__).resolve().parents[1]


class NotifySocket:
    """What systemd does: a datagram socket that collects (time, message) pairs."""

    def __init__(self, address: str):
        self.address = address
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind("\0" + address[1:] if address.startswith("@") else address)
        self.sock.settimeout(0.05)
        self.messages = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            self.messages.append((time.monotonic(), data.decode()))

    def wait_for(self, text, timeout=10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if any(text in m for _, m in self.messages):
                return True
            time.sleep(0.02)
        return False

    def close(self):
        self._stop.set()
        self._t.join(1)
        self.sock.close()


def _wait_for(cond, timeout=10.0):   # liveness only: a datagram reaches the socket thread
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


@pytest.fixture
def notify_path(tmp_path):
    ns = NotifySocket(str(tmp_path / "notify.sock"))
    yield ns
    ns.close()


def test_notify_messages_arrive_on_a_path_socket(notify_path):
    n = SystemdNotifier(notify_path.address)
    assert n.enabled
    assert n.ready("warm: cpu")
    assert n.status("5.0 Hz")
    assert n.notify(WATCHDOG=1)
    assert n.stopping()
    assert notify_path.wait_for("STOPPING=1")
    assert [m for _, m in notify_path.messages] == ["READY=1\nSTATUS=warm: cpu", "STATUS=5.0 Hz",
                                                    "WATCHDOG=1", "STOPPING=1"]


def test_notify_messages_arrive_on_an_abstract_socket():
    ns = NotifySocket(f"@edge-app-test-{uuid.uuid4().hex}")
    try:
        n = SystemdNotifier(ns.address)
        assert n.ready()
        assert ns.wait_for("READY=1")
    finally:
        ns.close()


def test_without_notify_socket_nothing_is_sent(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    n = SystemdNotifier()
    assert not n.enabled and not n.ready()


def test_a_vanished_systemd_socket_does_not_raise(tmp_path):
    n = SystemdNotifier(str(tmp_path / "gone.sock"))
    assert n.notify(WATCHDOG=1) is False and n.failed == 1


def test_watchdog_interval_from_environment():
    pid = str(os.getpid())
    assert watchdog_interval_s({"WATCHDOG_USEC": "30000000", "WATCHDOG_PID": pid}) == 30.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "30000000"}) == 30.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "30000000", "WATCHDOG_PID": "1"}) is None
    assert watchdog_interval_s({}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "soon"}) is None


def test_watchdog_is_rate_limited(notify_path):
    clock = [0.0]
    wd = Watchdog(SystemdNotifier(notify_path.address), 1.0, 0.5, clock=lambda: clock[0])
    sent = []
    for i in range(20):                       # 20 frames over 2 s at 10 Hz
        clock[0] = i * 0.1
        sent.append(wd.frame_published())
    assert sum(sent) == 4                      # every 0.5 s: 0.0, 0.5, 1.0, 1.5


def test_watchdog_pings_stop_when_frames_stop(notify_path, monkeypatch):
    """On virtual time (tests/virtual_clock.py): the loop, the grabber and the watchdog share
    the clock; every datagram is stamped with it as it is sent, and still goes to the socket."""
    monkeypatch.setenv("WATCHDOG_USEC", "200000")   # WatchdogSec=0.2 -> ping every 0.1 s
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    vc = VirtualClock()

    class StampedNotifier(SystemdNotifier):
        sent_at = []

        def notify(self, **fields):
            self.sent_at.append((vc.monotonic(), "\n".join(f"{k}={v}" for k, v in fields.items())))
            return super().notify(**fields)

    cfg = sort_config(runtime={"rate_hz": 10.0, "realtime": True, "status_every_s": 0.2,
                               "worker_join_timeout_s": 0.5})  # the stalled read never returns
    src = SyntheticSource(fps=20.0, live=True, stall_after=15, clock=vc)   # frames for 0.75 s, then none
    notifier = StampedNotifier(notify_path.address)
    pipe = Pipeline(cfg, make_stages(cfg), src, [], RunRequest("synthetic"), notifier=notifier, clock=vc.clock())
    stop = threading.Event()

    def body():
        def stopper():
            vc.sleep(2.0)
            stop.set()
        vc.thread(stopper, "stopper").start()
        return pipe.run(stop)
    vc.call(body)
    msgs = notifier.sent_at
    assert msgs[0][1].startswith("READY=1")
    pings = [t for t, m in msgs if "WATCHDOG=1" in m]
    assert src.stalled_at == pytest.approx(0.75)
    # while frames flow: a ping 0.1 to 0.2 s after the last (the period, then the next frame's
    # tick); none once they stopped
    gaps = [b - a for a, b in zip(pings, pings[1:])]
    assert len(pings) >= 4 and all(0.1 - 1e-6 <= g <= 0.2 + 1e-6 for g in gaps)
    assert pings[-1] <= src.stalled_at
    # the loop itself is alive (STATUS goes on) - only the watchdog tells systemd
    assert [t for t, m in msgs if m.startswith("STATUS=") and t > src.stalled_at + 0.5]
    # the same datagrams reached the socket
    assert _wait_for(lambda: len(notify_path.messages) == len(msgs))
    assert [m for _, m in notify_path.messages] == [m for _, m in msgs]


def test_sigterm_during_a_run_leaves_complete_readable_outputs(tmp_path):
    from edge_app.runtime.outputs.mcap_results import read_results

    proc = subprocess.Popen([sys.executable, str(ROOT / "tests" / "runtime_fakes.py"), str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        jsonl = tmp_path / "frames.jsonl"
        end = time.monotonic() + 30
        while time.monotonic() < end and (not jsonl.exists() or len(jsonl.read_text().splitlines()) < 10):
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "SIGTERM received" in out and "STOPPED" in out
    recs = [json.loads(line) for line in jsonl.read_text().splitlines()]   # every line parses
    assert len(recs) >= 10 and [r["frame"] for r in recs] == list(range(len(recs)))
    mcap = read_results(tmp_path / "results.mcap")                         # finished: summary + index
    assert [r["frame"] for r in mcap] == [r["frame"] for r in recs]
    timing = json.loads((tmp_path / "timing.json").read_text())
    assert timing["frames"] == len(recs)


def test_serve_under_a_fake_systemd(tmp_path, vtest, models_dir):
    """The real thing: models warm -> READY=1, frames -> WATCHDOG=1, SIGTERM -> STOPPING=1, exit 0."""
    video = vtest
    import yaml

    cfg = {"source": {"uri": str(video), "loop": True},
           "export": {"models_dir": str(models_dir)},
           "runtime": {"realtime": True, "control_endpoint": "tcp://127.0.0.1:*", "status_every_s": 0.5},
           "reid": {"enabled": False},
           "outputs": {"dir": str(tmp_path / "state"), "mcap": True}}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    ns = NotifySocket(str(tmp_path / "notify.sock"))
    env = dict(os.environ, NOTIFY_SOCKET=ns.address, WATCHDOG_USEC="2000000")
    code = ("import sys, logging; logging.basicConfig(level=logging.INFO);"
            "from edge_app.config import load_config; from edge_app.runtime.service import serve;"
            f"sys.exit(serve(load_config({str(tmp_path / 'config.yaml')!r}), 'config.yaml'))")
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert ns.wait_for("READY=1", timeout=60)
        assert ns.wait_for("WATCHDOG=1", timeout=30)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        ns.close()
    assert proc.returncode == 0, out
    texts = [m for _, m in ns.messages]
    ready = next(i for i, m in enumerate(texts) if "READY=1" in m)
    first_ping = next(i for i, m in enumerate(texts) if "WATCHDOG=1" in m)
    assert ready < first_ping and "STOPPING=1" in texts[-1]
    assert "Hz on cpu" in texts[ready]
    recs = [json.loads(x) for x in (tmp_path / "state" / "latest" / "frames.jsonl").read_text().splitlines()]
    assert recs
    from edge_app.runtime.outputs.mcap_results import read_results

    assert len(read_results(tmp_path / "state" / "latest" / "results.mcap")) == len(recs)
