"""The robot's pose in the map frame, for the target's map position (OCBP step 7).

Two inputs, chosen by ``runtime.pose.source``:
- ``frame``: the pose that came with the frame (a recording's ``/robot/pose`` channel);
  identity when a frame has none;
- ``zmq``: the newest message on a ZeroMQ SUB socket (``<topic> <json>``, JSON as
  :func:`edge_app.reid.geometry.pose_from_message` accepts: ``{"x", "y", "yaw"}``,
  ``{"position", "orientation"}`` or a 4x4 matrix), ignored once older than ``max_age_s``.
A malformed message is counted and dropped, never passed on.
"""
from __future__ import annotations

import json
import logging
import threading
import time
from typing import Optional

from edge_app.reid.geometry import pose_from_message

log = logging.getLogger(__name__)


class ZmqPoseInput:
    """Subscribes to pose messages in a thread and keeps only the newest valid one."""

    def __init__(self, endpoint: str, topic: str, max_age_s: float):
        import zmq

        self.endpoint, self.topic, self.max_age_s = endpoint, topic, max_age_s
        self._ctx = zmq.Context.instance()
        self._sock = self._ctx.socket(zmq.SUB)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.RCVTIMEO, 100)  # so the thread sees stop requests
        self._sock.setsockopt_string(zmq.SUBSCRIBE, topic)
        self._sock.connect(endpoint)
        self._latest: Optional[tuple] = None   # (monotonic time, message)
        self._lock = threading.Lock()
        self.received = 0
        self.rejected = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pose-input", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import zmq

        while not self._stop.is_set():
            try:
                raw = self._sock.recv()
            except zmq.Again:
                continue
            except zmq.ZMQError:
                return
            self.received += 1
            try:
                _topic, _, payload = raw.partition(b" ")
                msg = json.loads(payload)
                pose_from_message(msg)  # validate here: a bad message never reaches the target
            except (ValueError, TypeError) as e:
                self.rejected += 1
                if self.rejected <= 5:
                    log.warning("pose input %s: message dropped (%s)", self.endpoint, e)
                continue
            with self._lock:
                self._latest = (time.monotonic(), msg)

    def latest(self):
        """The newest valid pose message, or None when there is none younger than max_age_s."""
        with self._lock:
            item = self._latest
        if item is None or time.monotonic() - item[0] > self.max_age_s:
            return None
        return item[1]

    def stats(self) -> dict:
        return {"endpoint": self.endpoint, "received": self.received, "rejected": self.rejected,
                "fresh": self.latest() is not None}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._sock.close(0)


def robot_pose_for(frame, pose_input) -> Optional[object]:
    """The pose to use for ``frame``: the frame's own (recording), else the input's newest."""
    if getattr(frame, "robot_pose", None) is not None:
        return frame.robot_pose
    if pose_input is not None:
        return pose_input.latest()
    return None


def open_pose_input(settings) -> Optional[ZmqPoseInput]:
    if settings.source == "zmq":
        return ZmqPoseInput(settings.zmq_endpoint, settings.zmq_topic, settings.max_age_s)
    return None
