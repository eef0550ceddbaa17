"""Test doubles for runtime tests: a synthetic frame source and a timed detector.

The pipeline's own code (loop, grabber, timing, outputs, control, service) runs for real;
only the camera and the neural network are replaced, so a test controls frame rate and
stage cost exactly. ``python tests/runtime_fakes.py OUT_DIR`` runs a pipeline until
SIGTERM (the signal test).
"""
from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from edge_app.types import Detections, Frame  # noqa: E402

W, H = 160, 120


class SyntheticSource:
    """``n`` frames (None = endless) of two people walking; ``fps`` > 0 makes ``read``
    take 1/fps like a camera; ``stall_after`` frames, ``read`` blocks until ``release``.
    ``clock`` (a tests/virtual_clock.VirtualClock): reads take virtual time and frames are
    stamped with it."""

    name = "synthetic"

    def __init__(self, n=None, fps=0.0, live=False, stall_after=None, fail_after=None, clock=None):
        self.n, self.fps, self.is_live = n, fps or None, live
        self.clock = clock
        self.stall_after, self.fail_after = stall_after, fail_after
        self.skipped = 0
        self.delivered = 0
        self.release = threading.Event()
        self.stalled_at = None
        self.closed = False

    def read(self):
        if self.n is not None and self.delivered >= self.n:
            return None
        if self.fail_after is not None and self.delivered >= self.fail_after:
            raise OSError("device vanished (synthetic)")
        if self.stall_after is not None and self.delivered >= self.stall_after:
            self.stalled_at = self._now()
            if self.clock is not None:
                self.clock.wait(self.release, 1e6)
            else:
                self.release.wait()
            return None
        if self.fps:
            self._sleep(1.0 / self.fps)
        i = self.delivered
        self.delivered += 1
        img = np.full((H, W, 3), 40, np.uint8)
        img[:, (i * 3) % W] = 255
        return Frame(index=i, t=i / (self.fps or 25.0), bgr=img, t_capture=self._now())

    def _now(self) -> float:
        return self.clock.monotonic() if self.clock is not None else time.monotonic()

    def _sleep(self, seconds: float) -> None:
        if self.clock is not None:
            self.clock.sleep(seconds)
        else:
            time.sleep(seconds)

    def reopen(self):
        """A live camera reopened after a disconnect (sources/faulty.py reopens its inner source)."""
        self.reopened = getattr(self, "reopened", 0) + 1

    def close(self):
        self.closed = True
        self.release.set()


class TimedDetector:
    """Two people side by side moving right 2 px a frame; ``detect`` takes ``cost_s`` (of the
    virtual ``clock``'s time when one is given)."""

    def __init__(self, cost_s: float = 0.0, clock=None):
        self.cost_s = cost_s
        self.clock = clock
        self.calls = 0
        self.info = None

    def detect(self, bgr, frame_index=-1):
        self.calls += 1
        if self.cost_s:
            if self.clock is not None:
                self.clock.sleep(self.cost_s)
            else:
                time.sleep(self.cost_s)
        x = 10.0 + 2.0 * (frame_index % 30)
        boxes = np.array([[x, 20, x + 30, 100], [x + 35, 22, x + 65, 100]], np.float32)
        kpts = np.zeros((2, 17, 3), np.float32)
        kpts[:, :, 0] = boxes[:, None, 0] + 15
        kpts[:, :, 1] = np.linspace(25, 95, 17)[None]
        kpts[:, :, 2] = 0.9
        return Detections(boxes, np.array([0.9, 0.8], np.float32), kpts, None, None, frame_index)


def make_stages(cfg, cost_s: float = 0.0, clock=None):
    """Real tracker and group pipeline (when they are importable) behind the timed detector."""
    from edge_app.runtime.pipeline import ManualTarget, Stages
    from edge_app.tracking import make_tracker

    st = Stages(detector=TimedDetector(cost_s, clock))
    st.tracker = make_tracker(cfg.tracking)
    from edge_app.groups import GroupPipeline

    st.groups = GroupPipeline(cfg.groups)
    st.target = ManualTarget()
    return st


def sort_config(**over):
    from edge_app.config import config_from_dict

    d = {"tracking": {"tracker": "sort", "sort": {"min_hits": 1}}, "reid": {"enabled": False}}
    for k, v in over.items():
        d.setdefault(k, {}).update(v)
    return config_from_dict(d)


def _main(out_dir: str) -> int:
    """Run until SIGTERM with jsonl + MCAP (+thumbnails) outputs over an endless source."""
    import logging

    from edge_app.runtime.pipeline import Pipeline, RunRequest
    from edge_app.runtime.systemd import install_stop_signals

    logging.basicConfig(level=logging.INFO)
    cfg = sort_config(runtime={"rate_hz": 20.0, "realtime": False, "pace_ordered": True},
                      outputs={"mcap": True, "mcap_thumbnails": True, "flush_every_s": 0.1})
    stop = threading.Event()
    install_stop_signals(stop)
    pipe = Pipeline(cfg, make_stages(cfg), SyntheticSource(), [], RunRequest("synthetic", out_dir))
    from edge_app.runtime.outputs import open_outputs

    pipe.outputs = open_outputs(cfg.outputs, out_dir, 20.0)
    print("RUNNING", flush=True)
    pipe.run(stop)
    print("STOPPED", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1]))
