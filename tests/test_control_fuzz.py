"""Thousands of generated messages (hypothesis) at a running control socket and at the pose
input: multipart, empty, binary, huge, deeply nested, not JSON, wrong types, unknown
commands. Afterwards ping, set_target and clear_target still work, the pose input still
takes poses, nothing was restarted that did not have to be. Figures: printed (-s)."""
from __future__ import annotations

import json
import threading
import time
from collections import Counter

import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edge_app.runtime.control import ControlServer, control_request
from edge_app.runtime.pipeline import Pipeline, RunRequest
from edge_app.runtime.pose_input import ZmqPoseInput
from runtime_fakes import SyntheticSource, make_stages, sort_config

MAX_BYTES = 4096
scalars = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=False), st.text(max_size=20))
values = st.recursive(scalars, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=5), c, max_size=4),
                      max_leaves=10)


def _json(obj) -> bytes:
    return json.dumps(obj).encode()


KINDS = {
    "wrong_types": st.fixed_dictionaries({"cmd": st.sampled_from(["set_target", "status", "ping", "clear_target"]),
                                          "id": values}).map(_json),
    "unknown_cmd": st.dictionaries(st.text(max_size=8), values, max_size=5).map(_json),
    "not_object": values.filter(lambda v: not isinstance(v, dict)).map(_json),
    "binary": st.binary(min_size=1, max_size=300),
    "not_json": st.text(min_size=1, max_size=200).map(str.encode),
    "deep": st.tuples(st.integers(9, 2000), st.sampled_from([b"[", b'{"a":'])).map(
        lambda t: t[1] * t[0] + (b"1" + b"}" * t[0] if t[1] != b"[" else b"]" * t[0])),
    "huge": st.integers(MAX_BYTES + 1, 3 * MAX_BYTES).map(lambda n: b'{"cmd":"ping","p":"' + b"x" * n + b'"}'),
    "too_huge": st.just(b"x" * (4 * MAX_BYTES + 100)),   # over MAXMSGSIZE: ZeroMQ drops the peer
    "empty": st.just(b""),
}
message = st.one_of(*[s.map(lambda m, k=k: (k, [m])) for k, s in KINDS.items()],
                    st.lists(st.binary(max_size=50), min_size=2, max_size=5).map(lambda p: ("multipart", p)))
FIGURES: dict = {"control": Counter(), "pose": Counter()}


@pytest.fixture(scope="module")
def service():
    cfg = sort_config(runtime={"rate_hz": 20.0, "realtime": True, "worker_join_timeout_s": 1.0,
                               "control_snapshot_every_s": 0.05})
    pipe = Pipeline(cfg, make_stages(cfg), SyntheticSource(fps=40.0, live=True), [], RunRequest("synthetic"))
    pipe.control = ControlServer("ipc:///tmp/edge-app-fuzz-%d.sock" % id(pipe), pipe.handle_control,
                                 max_bytes=MAX_BYTES, max_depth=8)
    stop = threading.Event()
    th = threading.Thread(target=pipe.run, args=(stop,))
    th.start()
    t0 = time.monotonic()
    while pipe.timing.frames < 5 and time.monotonic() - t0 < 5:
        time.sleep(0.02)
    yield pipe
    stop.set()
    th.join(5)
    print("\nfuzz figures:", json.dumps({k: dict(v) for k, v in FIGURES.items()}, sort_keys=True))


def _send(endpoint, parts, timeout_ms=1000):
    s = zmq.Context.instance().socket(zmq.REQ)
    s.setsockopt(zmq.LINGER, 0)
    s.setsockopt(zmq.RCVTIMEO, timeout_ms)
    s.connect(endpoint)
    try:
        s.send_multipart(parts)
        return json.loads(s.recv())
    except zmq.Again:
        return None
    finally:
        s.close(0)


@settings(max_examples=100, deadline=None, suppress_health_check=list(HealthCheck))
@given(batch=st.lists(message, min_size=20, max_size=20))
def test_control_survives_any_message(service, batch):
    ep = service.control.endpoint
    for kind, parts in batch:
        reply = _send(ep, parts, 100 if kind == "too_huge" else 10000)   # liveness, not speed: generous on a loaded machine
        f = FIGURES["control"]
        f["sent"] += 1
        f[f"kind:{kind}"] += 1
        if kind == "too_huge":
            assert reply is None            # dropped by ZeroMQ (MAXMSGSIZE), never parsed
            f["dropped_by_maxmsgsize"] += 1
            continue
        assert isinstance(reply, dict) and isinstance(reply.get("ok"), bool), (kind, parts[:1], reply)
        f["replies_ok" if reply["ok"] else "replies_error"] += 1
        if kind in ("binary", "not_json", "deep", "huge", "empty", "multipart", "not_object"):
            assert reply["ok"] is False and reply["error"]
    assert _send(ep, [b'{"cmd": "ping"}']) == {"ok": True, "pong": True}


def _wait_applied(service, tid, timeout_s=2.0):
    """Until a frame after set_target reports the selection: with ``tid``, or lost (its track ended)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        target = service.last_result["target"] or {}
        if target.get("id") == tid or target.get("state") == "lost":
            return
        time.sleep(0.02)


def test_after_the_fuzz_every_command_still_works_and_the_socket_was_never_rebuilt(service):
    ep = service.control.endpoint
    assert control_request(ep, "ping", 15) == {"ok": True, "pong": True}
    # the fake people jump back every 30 frames and their new tracks are tentative for a few
    # frames: ask until a snapshot has a confirmed person, and select it again if its track
    # ended between the snapshot and the request (set_target then answers not ok) or between
    # the request and the next frame (the target is then reported lost, never with that id)
    end = time.monotonic() + 15
    reply, tid = {"ok": False}, None
    while time.monotonic() < end and not (reply["ok"] and (service.last_result["target"] or {}).get("id") == tid):
        if not reply["ok"] or (tid is not None and (service.last_result["target"] or {}).get("state") == "lost"):
            ids = control_request(ep, "status", 15)["status"]["person_ids"]
            if ids:
                tid = ids[0]
                reply = control_request(ep, "set_target", 15, id=tid)
                if reply["ok"]:
                    _wait_applied(service, tid)
                continue
        time.sleep(0.05)
    assert reply["ok"], reply
    assert service.last_result["target"]["id"] == tid
    assert control_request(ep, "clear_target", 15)["ok"]
    st_ = control_request(ep, "status", 15)["status"]
    assert st_["control"]["restarts"] == 0 and st_["control"]["alive"]
    assert sum(st_["control"]["refused"].values()) >= FIGURES["control"]["replies_error"] * 0.5
    FIGURES["control"]["control_restarts"] = st_["control"]["restarts"]
    FIGURES["control"]["loop_hz_during"] = round(st_["hz"], 2)


def test_a_failing_socket_is_rebuilt_and_status_counts_it(service):
    ctl = service.control
    real = ctl._reply
    calls = []

    def failing(parts):
        if not calls:
            calls.append(1)
            return object()   # socket.send raises on it inside the server loop: a socket failure
        return real(parts)

    ctl._reply = failing
    assert _send(ctl.endpoint, [b'{"cmd": "ping"}'], 500) is None     # that request is lost
    end = time.monotonic() + 5
    while time.monotonic() < end and ctl.restarts == 0:
        time.sleep(0.05)
    assert control_request(ctl.endpoint, "ping", timeout_s=5) == {"ok": True, "pong": True}
    st_ = control_request(ctl.endpoint, "status")["status"]
    assert st_["control"]["restarts"] == 1 and st_["control"]["alive"]
    assert st_["control_restarts"] == 1
    assert "TypeError" in st_["control"]["last_error"]


POSE_KINDS = dict(KINDS, no_stamp=st.just(_json({"x": 1.0, "y": 2.0, "yaw": 0.0})),
                  bad_pose=st.fixed_dictionaries({"x": values, "y": values, "yaw": values,
                                                  "stamp": st.just(1.0)}).map(_json))
pose_message = st.one_of(*[s.map(lambda m, k=k: (k, m)) for k, s in POSE_KINDS.items() if k != "too_huge"])


@pytest.fixture(scope="module")
def pose_pair():
    ctx = zmq.Context.instance()
    pub = ctx.socket(zmq.PUB)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    sub = ZmqPoseInput(f"tcp://127.0.0.1:{port}", "pose", max_age_s=5.0, max_bytes=MAX_BYTES)
    good = lambda x: b"pose " + _json({"x": x, "y": 0.0, "yaw": 0.0, "stamp": time.time()})  # noqa: E731
    end = time.monotonic() + 5
    while sub.latest() is None and time.monotonic() < end:
        pub.send(good(0.0))
        time.sleep(0.02)
    yield pub, sub, good
    sub.close()
    pub.close(0)


@settings(max_examples=50, deadline=None, suppress_health_check=list(HealthCheck))
@given(batch=st.lists(pose_message, min_size=40, max_size=40), multipart=st.booleans())
def test_pose_input_survives_any_message(pose_pair, batch, multipart):
    pub, sub, good = pose_pair
    for kind, body in batch:
        pub.send_multipart([b"pose", body] if multipart else [b"pose " + body])
        FIGURES["pose"]["sent"] += 1
        FIGURES["pose"][f"kind:{kind}"] += 1
    x = float(FIGURES["pose"]["sent"])
    pub.send(good(x))
    end = time.monotonic() + 3
    while time.monotonic() < end and (sub.latest() or {}).get("x") != x:
        time.sleep(0.005)
    assert sub.latest()["x"] == x            # still takes poses after the abuse
    s = sub.stats()
    assert s["alive"] and s["restarts"] == 0
    FIGURES["pose"]["rejected"] = s["rejected"]
    FIGURES["pose"]["restarts"] = s["restarts"]
