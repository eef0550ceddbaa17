"""Runtime controls over a ZeroMQ REP socket (default ``tcp://127.0.0.1:5561``).

Protocol: one JSON object per request, one JSON object per reply.

=========================================  ==========================================
request                                    reply
=========================================  ==========================================
``{"cmd": "ping"}``                        ``{"ok": true, "pong": true}``
``{"cmd": "status"}``                      ``{"ok": true, "status": {frame, hz, target, providers, ...}}``
``{"cmd": "timing"}``                      ``{"ok": true, "timing": <timing.json document>}``
``{"cmd": "set_target", "id": 3}``         ``{"ok": true, "target": {...}}`` (applied by the loop)
``{"cmd": "clear_target"}``                ``{"ok": true, "target": {...}}``
=========================================  ==========================================

A bad request gets ``{"ok": false, "error": "..."}``. The server thread never touches the
pipeline's state: it hands each request to a handler (the main loop answers it between
frames) and waits at most ``reply_timeout_s`` for the answer.
From a shell: ``python -m edge_app.runtime.control status`` (or ``set_target 3``).
"""
from __future__ import annotations

import json
import logging
import sys
import threading
from typing import Callable, Optional

import zmq

from edge_app.runtime.zmq_socket import bind_socket

log = logging.getLogger(__name__)

COMMANDS = ("ping", "status", "timing", "set_target", "clear_target")
POLL_MS = 100  # how often the server checks for stop


def check_request(req) -> Optional[str]:
    """Why ``req`` is not a valid control request, or None."""
    if not isinstance(req, dict):
        return "request must be a JSON object"
    cmd = req.get("cmd")
    if cmd not in COMMANDS:
        return f"unknown cmd {cmd!r} (known: {', '.join(COMMANDS)})"
    if cmd == "set_target":
        tid = req.get("id")
        if isinstance(tid, bool) or not isinstance(tid, int):
            return f"set_target needs an integer 'id' (a person track id), got {tid!r}"
    return None


class ControlServer:
    """REP socket in a thread; ``handler(request) -> reply dict`` does the work."""

    def __init__(self, endpoint: str, handler: Callable[[dict], dict],
                 context: Optional[zmq.Context] = None):
        self.handler = handler
        self._sock, self.endpoint = bind_socket(zmq.REP, endpoint, "runtime.control_endpoint", context)
        self.requests = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="control", daemon=True)
        self._thread.start()
        log.info("control socket on %s", self.endpoint)

    def _run(self) -> None:
        poller = zmq.Poller()
        poller.register(self._sock, zmq.POLLIN)
        try:
            while not self._stop.is_set():
                if not dict(poller.poll(POLL_MS)):
                    continue
                raw = self._sock.recv()
                self.requests += 1
                self._sock.send(json.dumps(self._answer(raw)).encode())
        finally:
            self._sock.close(linger=0)

    def _answer(self, raw: bytes) -> dict:
        try:
            req = json.loads(raw)
        except (ValueError, UnicodeDecodeError) as e:
            return {"ok": False, "error": f"not JSON: {e}"}
        why = check_request(req)
        if why:
            return {"ok": False, "error": why}
        if req["cmd"] == "ping":
            return {"ok": True, "pong": True}
        try:
            return self.handler(req)
        except Exception as e:  # noqa: BLE001 - a failing command must not kill the server
            log.exception("control %s failed", req.get("cmd"))
            return {"ok": False, "error": f"{type(e).__name__}: {e}"}

    def close(self, timeout: float = 2.0) -> None:
        self._stop.set()
        self._thread.join(timeout)


def control_request(endpoint: str, cmd: str, timeout_s: float = 3.0, **args) -> dict:
    """One request/reply round trip (a fresh REQ socket, so a timeout leaves no bad state)."""
    ctx = zmq.Context.instance()
    sock = ctx.socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RCVTIMEO, int(timeout_s * 1000))
    sock.setsockopt(zmq.SNDTIMEO, int(timeout_s * 1000))
    try:
        sock.connect(endpoint)
        sock.send(json.dumps(dict(cmd=cmd, **args)).encode())
        return json.loads(sock.recv())
    except zmq.Again:
        raise TimeoutError(f"{endpoint}: no reply to {cmd!r} within {timeout_s} s") from None
    finally:
        sock.close(linger=0)


def main(argv=None) -> int:
    """``python -m edge_app.runtime.control [--endpoint E] CMD [ID]``."""
    import argparse

    p = argparse.ArgumentParser(description="edge_app runtime controls")
    p.add_argument("--endpoint", default="tcp://127.0.0.1:5561")
    p.add_argument("cmd", choices=COMMANDS)
    p.add_argument("id", nargs="?", type=int)
    a = p.parse_args(argv)
    args = {"id": a.id} if a.cmd == "set_target" else {}
    reply = control_request(a.endpoint, a.cmd, **args)
    print(json.dumps(reply, indent=2))
    return 0 if reply.get("ok") else 1


if __name__ == "__main__":
    sys.exit(main())
