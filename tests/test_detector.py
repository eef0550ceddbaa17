"""The exported YOLO11n-pose on real images: counts, keypoints, FP16 parity, letterbox."""
from __future__ import annotations

import json

import numpy as np
import onnxruntime as ort
import pytest

from edge_app.inference.pose import Letterbox, PoseDecoder, letterbox
from edge_app.types import KEYPOINT_NAMES

K = {n: i for i, n in enumerate(KEYPOINT_NAMES)}


def test_bus_has_four_people(detector, bus_bgr):
    det = detector.detect(bus_bgr)
    # Ultralytics' own demo finds 4 people on bus.jpg (3 standing in full view + 1 cut by the border).
    assert len(det) == 4
    assert (det.scores[:3] > 0.8).all()
    h, w = bus_bgr.shape[:2]
    assert (det.boxes[:, [0, 2]] >= 0).all() and (det.boxes[:, [0, 2]] <= w).all()
    assert (det.boxes[:, [1, 3]] >= 0).all() and (det.boxes[:, [1, 3]] <= h).all()


def test_zidane_has_two_people(detector, zidane_bgr):
    det = detector.detect(zidane_bgr)
    assert len(det) == 2
    assert (det.scores > 0.8).all()
    # Both are large, close-range people: boxes taller than half the image.
    assert ((det.boxes[:, 3] - det.boxes[:, 1]) > zidane_bgr.shape[0] / 2).all()


def test_keypoints_plausible(detector, bus_bgr):
    """Nose above hips above ankles for the confidently seen, upright people in bus.jpg."""
    det = detector.detect(bus_bgr)
    checked = 0
    for box, kp in zip(det.boxes, det.keypoints):
        conf = kp[:, 2]
        need = [K["nose"], K["left_hip"], K["right_hip"], K["left_ankle"], K["right_ankle"]]
        if (conf[need] < 0.5).any():
            continue
        nose_y = kp[K["nose"], 1]
        hip_y = kp[[K["left_hip"], K["right_hip"]], 1].mean()
        ankle_y = kp[[K["left_ankle"], K["right_ankle"]], 1].mean()
        assert nose_y < hip_y < ankle_y
        # Confident keypoints fall inside (or very near) their person's box.
        vis = kp[conf > 0.5, :2]
        assert (vis[:, 0] > box[0] - 20).all() and (vis[:, 0] < box[2] + 20).all()
        assert (vis[:, 1] > box[1] - 20).all() and (vis[:, 1] < box[3] + 20).all()
        checked += 1
    assert checked >= 2  # the third standing person has an unconfident nose (seen from the side)


def test_fp16_agrees_with_fp32(cfg, models_dir, bus_bgr, zidane_bgr):
    from export.detector import _match_deviation

    dec = PoseDecoder(cfg.detector)
    s32 = ort.InferenceSession(str(models_dir / "yolo11n-pose.fp32.onnx"), providers=["CPUExecutionProvider"])
    s16 = ort.InferenceSession(str(models_dir / "yolo11n-pose.fp16.onnx"), providers=["CPUExecutionProvider"])
    for img in (bus_bgr, zidane_bgr):
        a, b = dec.run(s32, img), dec.run(s16, img)
        assert len(a) == len(b)
        box_dev, kpt_dev, matched = _match_deviation(a, b)
        assert matched == len(a)
        assert box_dev <= cfg.export.fp16_max_box_dev_px
        assert kpt_dev <= cfg.export.fp16_max_kpt_dev_px
    # The deviations measured at export time are recorded in the manifest.
    manifest = json.loads((models_dir / "manifest.json").read_text())
    fp16 = next(m for m in manifest["models"] if m["name"] == "yolo11n-pose" and m["precision"] == "fp16")
    par = fp16["fp16_parity"]
    assert set(par["images"]) >= {"bus.jpg", "zidane.jpg"}
    assert any(k.startswith("vtest.avi#") for k in par["images"])
    assert 0 <= par["max_box_dev_px"] <= cfg.export.fp16_max_box_dev_px


@pytest.mark.parametrize("shape", [(480, 640), (1080, 810), (720, 1280), (333, 500), (640, 640)])
def test_letterbox_round_trip(shape):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (*shape, 3), dtype=np.uint8)
    blob, lb = letterbox(img, 640)
    assert blob.shape == (1, 3, 640, 640) and blob.dtype == np.float32
    assert 0.0 <= blob.min() and blob.max() <= 1.0
    pts = rng.uniform([0, 0], [shape[1], shape[0]], size=(50, 2)).astype(np.float32)
    back = lb.to_original(lb.to_input(pts))
    np.testing.assert_allclose(back, pts, atol=1e-3)
    # Image corners land inside the input square, padding is symmetric.
    corners = lb.to_input(np.array([[0, 0], [shape[1], shape[0]]], np.float32))
    assert corners.min() >= -0.5 and corners.max() <= 640.5
    assert abs(corners[0, 0] - (640 - corners[1, 0])) <= 1.0


def test_letterbox_pixels_land_where_mapped():
    """A white square drawn in the original appears where to_input says it should."""
    img = np.zeros((300, 600, 3), np.uint8)
    img[100:150, 400:450] = 255
    blob, lb = letterbox(img, 320)
    centre = lb.to_input(np.array([[425.0, 125.0]], np.float32))[0]
    ch = blob[0, 0]
    ys, xs = np.nonzero(ch > 0.9)
    assert abs(xs.mean() - centre[0]) < 1.5 and abs(ys.mean() - centre[1]) < 1.5


def test_letterbox_rejects_bad_images():
    with pytest.raises(ValueError, match="HxWx3 uint8"):
        letterbox(np.zeros((10, 10), np.uint8), 640)
    with pytest.raises(ValueError, match="HxWx3 uint8"):
        letterbox(np.zeros((10, 10, 3), np.float32), 640)


def test_decode_rejects_wrong_output_shape(cfg):
    dec = PoseDecoder(cfg.detector)
    with pytest.raises(ValueError, match=r"\[1, 56, N\]"):
        dec.decode(np.zeros((1, 57, 10), np.float32), Letterbox(1.0, 0, 0, 10, 10))


def test_thresholds_from_config(cfg, models_dir, bus_bgr):
    from dataclasses import replace

    from edge_app.inference.pose import PoseDetector

    strict = PoseDetector(models_dir, replace(cfg.detector, conf_threshold=0.8), cfg.inference)
    loose = PoseDetector(models_dir, replace(cfg.detector, conf_threshold=0.25), cfg.inference)
    assert len(strict.detect(bus_bgr)) == 3 < len(loose.detect(bus_bgr))
    one = PoseDetector(models_dir, replace(cfg.detector, max_detections=1), cfg.inference)
    assert len(one.detect(bus_bgr)) == 1
