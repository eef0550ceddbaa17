"""The RealSense source (sources/realsense.py) on librealsense's software_device: the real
source class through pyrealsense2's pipeline and align (frames, depth in metres, intrinsics
from the stream profile, hardware timestamps on the wall clock, serial selection, reconnect),
the same checks as the oak conversion and the live-source reconnect."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from optional import need

rs = need("pyrealsense2")

from edge_app.sources import SourceError, open_source  # noqa: E402
from edge_app.sources.realsense import RealSenseSource  # noqa: E402
from edge_app.sources.settings import SourceSettings  # noqa: E402
from edge_app.types import Intrinsics  # noqa: E402

W, H, FPS = 64, 48, 30


class SoftwareCamera:
    """A librealsense software_device with a colour and a depth sensor (same intrinsics, identity
    extrinsics) and a thread feeding them frames on a hardware clock; ``pause`` stops the frames
    (a camera that stopped streaming), ``resume`` starts them again."""

    def __init__(self, serial="SW0001"):
        self.dev = rs.software_device()
        self.dev.register_info(rs.camera_info.serial_number, serial)
        self.dev.register_info(rs.camera_info.name, "edge_app software camera")
        self.depth_sensor, self.colour_sensor = self.dev.add_sensor("Depth"), self.dev.add_sensor("Color")
        intr = rs.intrinsics()
        intr.width, intr.height, intr.ppx, intr.ppy, intr.fx, intr.fy = W, H, 31.5, 23.5, 50.0, 51.0
        intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
        self.dp = self.depth_sensor.add_video_stream(self._stream(rs.stream.depth, 0, 2, rs.format.z16, intr))
        self.depth_sensor.add_read_only_option(rs.option.depth_units, 0.001)
        self.cp = self.colour_sensor.add_video_stream(self._stream(rs.stream.color, 1, 3, rs.format.bgr8, intr))
        ext = rs.extrinsics()
        ext.rotation, ext.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0]
        self.dp.register_extrinsics_to(self.cp, ext)
        self.dev.create_matcher(rs.matchers.default)
        self.n = 0
        self._run = threading.Event()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._feed, daemon=True)

    @staticmethod
    def _stream(kind, uid, bpp, fmt, intr):
        v = rs.video_stream()
        v.type, v.index, v.uid, v.width, v.height, v.fps, v.bpp, v.fmt, v.intrinsics = \
            kind, 0, uid, W, H, FPS, bpp, fmt, intr
        return v

    def images(self, i):
        colour = np.zeros((H, W, 3), np.uint8)
        colour[:, :, 2] = (10 * i) % 256
        colour[:, :W // 2, 1] = 200
        depth = np.full((H, W), 1500 + i, np.uint16)
        depth[5, 7] = 0   # no reading
        return colour, depth

    def _frame(self, pixels, bpp, profile, i):
        f = rs.software_video_frame()
        f.pixels, f.bpp, f.stride = pixels, bpp, W * bpp
        f.timestamp, f.domain, f.frame_number = 5000.0 + i * 1000.0 / FPS, rs.timestamp_domain.hardware_clock, i
        f.profile = profile.as_video_stream_profile()
        return f

    def _feed(self):
        while not self._stop.is_set():
            if not self._run.wait(0.05):
                continue
            colour, depth = self.images(self.n)
            d = self._frame(depth, 2, self.dp, self.n)
            d.depth_units = 0.001
            self.depth_sensor.on_video_frame(d)
            self.colour_sensor.on_video_frame(self._frame(colour, 3, self.cp, self.n))
            self.n += 1
            time.sleep(1.0 / FPS)

    def start(self):
        self._run.set()
        self.thread.start()
        return self

    def pause(self):
        self._run.clear()

    def resume(self):
        self._run.set()

    def stop(self):
        self._stop.set()
        self.thread.join(2)


def _settings():
    return SourceSettings(camera_width=W, camera_height=H, camera_fps=FPS)


@pytest.fixture
def camera():
    cam = SoftwareCamera().start()
    yield cam
    cam.stop()


def test_frames_depth_in_metres_intrinsics_and_hardware_stamps(camera):
    src = RealSenseSource(_settings(), device=camera.dev, timeout_ms=2000)
    try:
        assert src.is_live and src.serial == "SW0001" and src.depth_scale == pytest.approx(0.001)
        frames = [src.read() for _ in range(5)]
    finally:
        src.close()
    for k, f in enumerate(frames):
        assert f.index == k and f.bgr.shape == (H, W, 3) and f.bgr.dtype == np.uint8
        assert f.intrinsics == Intrinsics(50.0, 51.0, 31.5, 23.5, W, H)
        assert f.depth.dtype == np.float32 and f.depth.shape == (H, W) and np.isnan(f.depth[5, 7])
    # colour and depth of one capture: the feeder's frame n has red 10 n and depth 1500 + n mm;
    # librealsense's syncer pairs the two streams by timestamp, and on a loaded machine the
    # software sensors' threads may hand it the neighbouring depth frame (at most one off)
    for f in frames:
        n = int(f.bgr[0, -1, 2]) // 10
        m = round(float(f.depth[0, 0]) * 1000) - 1500
        assert f.bgr[0, 0, 1] == 200 and abs(m - n) <= 1
        assert f.depth[0, 0] == pytest.approx((1500 + m) / 1000, abs=1e-6)   # whole millimetres, in metres
    ts = [f.t for f in frames]
    assert ts[0] == 0.0 and all(b > a for a, b in zip(ts, ts[1:]))
    assert np.allclose(np.diff(ts) * FPS, np.round(np.diff(ts) * FPS), atol=1e-3)   # whole camera periods
    # the hardware clock (5 s after power-up) mapped onto the wall clock, not 1970
    assert abs(frames[0].stamp - time.time()) < 60
    assert frames[-1].stamp - frames[0].stamp == pytest.approx(ts[-1], abs=1e-6)


def test_no_camera_and_a_wrong_serial_are_named(camera):
    with pytest.raises(SourceError, match="no RealSense camera connected|no camera with serial"):
        open_source("realsense:000000000000", _settings())
    with pytest.raises(SourceError, match=r"realsense:SW9: no camera with serial SW9 \(connected: SW0001\)"):
        RealSenseSource(_settings(), "SW9", device=camera.dev)
    src = RealSenseSource(_settings(), "SW0001", device=camera.dev)   # the serial asked for
    assert src.name == "realsense:SW0001" and src.read().index == 0
    src.close()


def test_stalled_camera_raises_and_reconnects_through_the_grabber(camera):
    from edge_app.runtime.grabber import LatestFrameGrabber, ReconnectPolicy

    src = RealSenseSource(_settings(), device=camera.dev, timeout_ms=300)
    g = LatestFrameGrabber(src, reconnect=ReconnectPolicy(0.05, 0.2, 0)).start()
    try:
        end = time.monotonic() + 10                     # liveness only: the camera streams
        while g.delivered < 3 and time.monotonic() < end:
            time.sleep(0.02)
        before = g.delivered
        assert before >= 3
        camera.pause()                                  # the camera stops streaming
        end = time.monotonic() + 5
        while not g.source_lost and time.monotonic() < end:
            time.sleep(0.02)
        assert g.source_lost and "no frames" in (g.last_source_error or "")
        time.sleep(0.5)
        camera.resume()
        end = time.monotonic() + 10
        while (g.source_lost or g.delivered <= before + 3) and time.monotonic() < end:
            time.sleep(0.02)
        assert not g.source_lost and g.reconnects >= 1 and g.delivered > before + 3
    finally:
        g.close()
        src.close()
