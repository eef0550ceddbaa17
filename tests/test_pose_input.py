"""Robot pose inputs: recorded with the frames, or a ZeroMQ topic; bad messages dropped."""
from __future__ import annotations

import json
import time

import numpy as np
import pytest
import zmq

from edge_app.runtime.pose_input import ZmqPoseInput, robot_pose_for
from edge_app.sources import open_source
from edge_app.sources.recording import FrameRecorder
from edge_app.types import Frame


def test_pose_recorded_with_frames_replays(tmp_path):
    path = tmp_path / "r.mcap"
    with FrameRecorder(path) as rec:
        for i in range(4):
            pose = {"x": 0.5 * i, "y": 1.0, "yaw": 0.1 * i} if i != 2 else None
            rec.write(Frame(index=i, t=0.2 * i, bgr=np.full((24, 32, 3), 50, np.uint8), robot_pose=pose))
    frames = list(open_source(str(path)))
    assert [f.index for f in frames] == [0, 1, 2, 3]
    assert frames[1].robot_pose == {"x": 0.5, "y": 1.0, "yaw": pytest.approx(0.1)}
    assert frames[2].robot_pose is None
    assert robot_pose_for(frames[3], None) == frames[3].robot_pose
    assert robot_pose_for(frames[2], None) is None


def _publisher():
    ctx = zmq.Context.instance()
    pub = ctx.socket(zmq.PUB)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    return pub, f"tcp://127.0.0.1:{port}"


def _wait(cond, timeout=3.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return True
        time.sleep(0.02)
    return False


def test_zmq_pose_input_keeps_newest_valid_message():
    pub, endpoint = _publisher()
    sub = ZmqPoseInput(endpoint, "pose", max_age_s=0.5)
    try:
        # PUB/SUB joins asynchronously: publish until the first message arrives.
        assert _wait(lambda: (pub.send(b"pose " + json.dumps({"x": 1.0, "y": 2.0, "yaw": 0.0}).encode()),
                              sub.latest() is not None)[1])
        pub.send(b"pose " + json.dumps({"x": 3.0, "y": 4.0, "yaw": 0.5}).encode())
        assert _wait(lambda: (sub.latest() or {}).get("x") == 3.0)
        pub.send(b"pose {not json")
        pub.send(b"pose " + json.dumps({"x": "far"}).encode())
        assert _wait(lambda: sub.rejected == 2)
        assert sub.latest()["x"] == 3.0          # bad messages never replace a good one
        frame = Frame(index=0, t=0.0, bgr=np.zeros((8, 8, 3), np.uint8))
        assert robot_pose_for(frame, sub)["y"] == 4.0
        time.sleep(0.6)
        assert sub.latest() is None                # stale: older than max_age_s
        assert sub.stats()["received"] >= 4
    finally:
        sub.close()
        pub.close(0)
