"""Every frame source: video, image folder + depth, MCAP recording round trip, OAK conversion."""
from __future__ import annotations

import numpy as np
import cv2
import pytest
import yaml

from edge_app.sources import SourceError, open_source
from edge_app.sources.recording import FrameRecorder, RecordingSource
from edge_app.sources.settings import SourceSettings
from edge_app.types import Frame, Intrinsics


def test_video_source_reads_vtest(vtest):
    with open_source(str(vtest)) as src:
        assert src.fps == pytest.approx(10.0, abs=0.1) or src.fps > 0
        frames = []
        for f in src:
            frames.append(f)
            if len(frames) == 5:
                break
    assert [f.index for f in frames] == [0, 1, 2, 3, 4]
    assert frames[0].bgr.shape == (576, 768, 3)
    assert frames[0].depth is None and frames[0].intrinsics is None
    assert frames[1].t > frames[0].t


def test_video_source_counts_all_795_frames(vtest):
    with open_source(str(vtest)) as src:
        n = sum(1 for _ in src)
    assert n == 795 and src.skipped == 0


def _write_rgbd_folder(tmp_path, n=4, h=48, w=64):
    rgb, dep = tmp_path / "rgb", tmp_path / "depth"
    rgb.mkdir()
    dep.mkdir()
    for i in range(n):
        img = np.full((h, w, 3), 40 * i, np.uint8)
        cv2.imwrite(str(rgb / f"{i:04d}.png"), img)
        d = np.full((h, w), 1000 + 100 * i, np.uint16)
        d[0, 0] = 0  # no reading
        cv2.imwrite(str(dep / f"{i:04d}.png"), d)
    intr = tmp_path / "intrinsics.yaml"
    intr.write_text(yaml.safe_dump({"fx": 50.0, "fy": 51.0, "cx": 32.0, "cy": 24.0, "width": w, "height": h}))
    return rgb, dep, intr


def test_image_folder_with_depth_and_intrinsics(tmp_path):
    rgb, dep, intr = _write_rgbd_folder(tmp_path)
    s = SourceSettings(depth_dir=str(dep), intrinsics=str(intr))
    frames = list(open_source(str(rgb), s))
    assert len(frames) == 4
    f = frames[2]
    assert f.depth.dtype == np.float32 and f.depth.shape == (48, 64)
    assert f.depth[5, 5] == pytest.approx(1.2)
    assert np.isnan(f.depth[0, 0])  # 0 = no reading -> NaN, never 0 m
    assert f.intrinsics == Intrinsics(50.0, 51.0, 32.0, 24.0, 64, 48)


def test_image_folder_skips_unreadable_and_misaligned_depth(tmp_path):
    rgb, dep, intr = _write_rgbd_folder(tmp_path)
    (rgb / "0001.png").write_bytes(b"not a png")
    cv2.imwrite(str(dep / "0002.png"), np.zeros((10, 10), np.uint16))  # wrong size
    src = open_source(str(rgb), SourceSettings(depth_dir=str(dep)))
    frames = list(src)
    assert len(frames) == 3 and src.skipped == 1
    assert frames[1].depth is None          # misaligned depth dropped, colour kept
    assert src.depth_problems == 1


def test_bad_sources_name_the_path(tmp_path):
    with pytest.raises(SourceError, match="nope.avi"):
        open_source(str(tmp_path / "nope.avi"))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SourceError, match="no images"):
        open_source(str(empty))
    with pytest.raises(SourceError, match="camera:N"):
        open_source("camera:x")
    bad = tmp_path / "k.yaml"
    bad.write_text("fx: 1\n")
    (empty / "a.png").write_bytes(cv2.imencode(".png", np.zeros((9, 9, 3), np.uint8))[1].tobytes())
    with pytest.raises(SourceError, match=r"k.yaml: intrinsics lack fy"):
        open_source(str(empty), SourceSettings(intrinsics=str(bad)))


def test_recording_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    k = Intrinsics(300.0, 300.0, 80.0, 60.0, 160, 120)
    frames = []
    for i in range(6):
        yy, xx = np.mgrid[0:120, 0:160]
        bgr = np.stack([xx * 1.5, yy * 2, (xx + yy + 20 * i) % 255], -1).astype(np.uint8)
        depth = rng.uniform(0.5, 6.0, (120, 160)).astype(np.float32)
        depth[:3] = np.nan
        frames.append(Frame(index=i, t=0.2 * i, bgr=bgr, depth=depth if i != 3 else None, intrinsics=k))
    path = tmp_path / "rec.mcap"
    with FrameRecorder(path) as rec:
        for f in frames:
            rec.write(f)
    out = list(open_source(str(path)))
    assert [f.index for f in out] == list(range(6))
    for a, b in zip(frames, out):
        assert b.t == pytest.approx(a.t)
        assert b.intrinsics == k
        assert np.abs(b.bgr.astype(int) - a.bgr.astype(int)).mean() < 3  # JPEG
        if a.depth is None:
            assert b.depth is None
        else:
            valid = np.isfinite(a.depth)
            np.testing.assert_allclose(b.depth[valid], a.depth[valid], atol=0.0006)  # mm quantisation
            assert np.isnan(b.depth[~valid]).all()
    # Replay is deterministic: a second pass gives the same bytes.
    again = list(RecordingSource(str(path), SourceSettings()))
    assert all(np.array_equal(a.bgr, b.bgr) for a, b in zip(out, again))


def test_truncated_recording_replays_what_it_has(tmp_path):
    path = tmp_path / "rec.mcap"
    with FrameRecorder(path, chunk_bytes=1) as rec:  # one chunk per message
        for i in range(10):
            rec.write(Frame(index=i, t=i * 0.1, bgr=np.full((32, 32, 3), i * 20, np.uint8)))
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    got = list(open_source(str(cut)))
    assert 3 <= len(got) < 10
    assert [f.index for f in got] == list(range(len(got)))


def test_oak_conversion_from_hand_built_messages():
    dai = pytest.importorskip("depthai")
    from edge_app.sources.oak import frame_from_messages

    h, w = 120, 160
    colour = dai.ImgFrame()
    bgr = np.zeros((h, w, 3), np.uint8)
    bgr[:, :, 2] = 200
    colour.setCvFrame(bgr, dai.ImgFrame.Type.BGR888i)
    K = [[100.0, 0.0, 80.0], [0.0, 101.0, 60.0], [0.0, 0.0, 1.0]]
    colour.setTransformation(dai.ImgTransformation(w, h, K))
    depth = dai.ImgFrame()
    raw = np.full((h, w), 2500, np.uint16)
    raw[10, 10] = 0
    depth.setFrame(raw)
    depth.setType(dai.ImgFrame.Type.RAW16)
    depth.setWidth(w)
    depth.setHeight(h)
    f = frame_from_messages(7, colour, depth, 0.001)
    assert f.index == 7
    assert f.bgr.shape == (h, w, 3) and f.bgr[0, 0, 2] == 200
    assert f.intrinsics == Intrinsics(100.0, 101.0, 80.0, 60.0, w, h)
    assert f.depth[0, 0] == pytest.approx(2.5) and np.isnan(f.depth[10, 10])


def test_oak_conversion_rejects_misaligned_depth():
    dai = pytest.importorskip("depthai")
    from edge_app.sources.oak import frame_from_messages

    colour = dai.ImgFrame()
    colour.setCvFrame(np.zeros((120, 160, 3), np.uint8), dai.ImgFrame.Type.BGR888i)
    colour.setTransformation(dai.ImgTransformation(160, 120, [[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]]))
    depth = dai.ImgFrame()
    depth.setFrame(np.zeros((60, 80), np.uint16))
    depth.setType(dai.ImgFrame.Type.RAW16)
    depth.setWidth(80)
    depth.setHeight(60)
    with pytest.raises(SourceError, match="not aligned"):
        frame_from_messages(0, colour, depth)
