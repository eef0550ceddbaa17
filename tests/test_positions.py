"""Camera-frame person positions from constructed depth images and keypoints."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from edge_app.tracking.positions import TORSO, person_xyz
from edge_app.tracking.settings import PositionSettings
from edge_app.types import Intrinsics

K = Intrinsics(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480)
BOX = np.array([[200.0, 100.0, 280.0, 400.0]])  # a person left of centre


def scene(person_z=3.0, background_z=8.0):
    depth = np.full((480, 640), background_z, np.float32)
    depth[100:400, 200:280] = person_z
    return depth


def torso_kpts(conf=0.9):
    k = np.zeros((1, 17, 3), np.float32)
    k[0, TORSO] = [[220, 150, conf], [260, 150, conf], [225, 260, conf], [255, 260, conf]]
    return k


def test_torso_depth_deprojected():
    xyz = person_xyz(BOX, torso_kpts(), scene(), K)
    u, v = np.mean([220, 260, 225, 255]), np.mean([150, 150, 260, 260])
    np.testing.assert_allclose(xyz[0], [(u - 320) * 3 / 500, (v - 240) * 3 / 500, 3.0], rtol=1e-6)


def test_invalid_readings_and_one_outlier_keypoint_are_ignored():
    d = scene()
    d[145:156, 215:226] = 0.0       # left shoulder: no reading
    d[145:156, 255:266] = np.nan    # right shoulder: NaN
    k = torso_kpts()
    k[0, TORSO[2], :2] = [150, 260]  # left hip keypoint lands on the background (8 m)
    k[0, TORSO[3], :2] = [255, 262]
    d[262, 255] = np.inf             # an inf pixel inside the window
    z = person_xyz(BOX, k, d, K)[0, 2]
    # shoulders give nothing; hips give 8 and 3 -> median of the two is 5.5 (robust to zeros/NaN/inf)
    assert z == pytest.approx(5.5)
    k[0, TORSO[0], :2] = [230, 170]  # add a valid shoulder: median of (3, 8, 3) = 3
    assert person_xyz(BOX, k, d, K)[0, 2] == pytest.approx(3.0)


def test_low_confidence_keypoints_fall_back_to_box_centre():
    d = scene()
    d[100:400, 200:280] = 8.0
    d[220:280, 228:252] = 2.5         # only the box's central region holds the person
    xyz = person_xyz(BOX, torso_kpts(conf=0.2), d, K)
    assert xyz[0, 2] == pytest.approx(2.5)
    assert xyz[0, 0] == pytest.approx((240 - 320) * 2.5 / 500)
    assert person_xyz(BOX, None, d, K)[0, 2] == pytest.approx(2.5)


def test_no_usable_depth_gives_nan_never_a_guess():
    d = scene()
    d[100:400, 200:280] = 0.0
    boxes = np.r_[BOX, [[400.0, 100.0, 480.0, 400.0]]]
    d[100:400, 400:480] = 4.0
    kp = np.concatenate([torso_kpts(), np.zeros((1, 17, 3), np.float32)])
    xyz = person_xyz(boxes, kp, d, K)
    assert np.isnan(xyz[0]).all()
    assert xyz[1, 2] == pytest.approx(4.0)
    assert np.isnan(person_xyz(boxes, kp, None, K)).all()
    assert np.isnan(person_xyz(boxes, kp, d, None)).all()
    assert person_xyz(np.zeros((0, 4)), None, d, K).shape == (0, 3)


def test_depth_at_another_resolution_is_scaled():
    full = person_xyz(BOX, torso_kpts(), scene(), K)
    half = person_xyz(BOX, torso_kpts(), scene()[::2, ::2], K)
    np.testing.assert_allclose(half, full, rtol=1e-6)


def test_bad_depth_shape_is_an_error():
    with pytest.raises(ValueError, match="depth must be a 2-D"):
        person_xyz(BOX, None, np.zeros((480, 640, 3)), K)


def with_(**kw):
    return dataclasses.replace(PositionSettings(), **kw)


def test_every_position_key_changes_the_result():
    k = torso_kpts(conf=0.4)
    d = scene()
    # conf 0.4 is under the default threshold 0.5: box fallback (central 30%)
    d[100:400, 200:280] = 3.0
    d[190:310, 228:252] = 2.0        # the box centre region reads 2 m, torso keypoints 3 m
    base = person_xyz(BOX, k, d, K)[0, 2]
    assert base == pytest.approx(2.0)
    assert person_xyz(BOX, k, d, K, with_(keypoint_conf_threshold=0.3))[0, 2] == pytest.approx(3.0)
    # window: a 0-px window at the keypoint hits a 5 m speck; the 2-px window's median does not
    d2 = d.copy()
    for x, y, _ in torso_kpts()[0, TORSO]:
        d2[int(y), int(x)] = 5.0
    s = with_(keypoint_conf_threshold=0.3)
    assert person_xyz(BOX, k, d2, K, s)[0, 2] == pytest.approx(3.0)
    assert person_xyz(BOX, k, d2, K, dataclasses.replace(s, keypoint_window_px=0))[0, 2] == pytest.approx(5.0)
    # fraction: the whole box pools mostly 3 m readings
    assert person_xyz(BOX, k, d, K, with_(box_center_fraction=1.0))[0, 2] == pytest.approx(3.0)
    # min valid pixels: the 30% centre has 24x90 pixels
    assert np.isnan(person_xyz(BOX, k, d, K, with_(min_valid_pixels=10_000))).all()
    # depth range
    assert np.isnan(person_xyz(BOX, k, d, K, with_(min_depth_m=2.5))).all()  # centre reads 2 m only
    assert np.isnan(person_xyz(BOX, k, d, K, with_(max_depth_m=1.5))).all()
    assert person_xyz(BOX, k, d, K, with_(max_depth_m=2.5, box_center_fraction=1.0))[0, 2] == \
        pytest.approx(2.0)


# --------------------------------------------------------------------------- occlusion

TARGET_BOX = [200.0, 100.0, 280.0, 400.0]     # 5 m away
CROSSER_BOX = [235.0, 80.0, 335.0, 440.0]     # 2 m away, in front of the target's right part


def occlusion_scene():
    d = np.full((480, 640), 9.0, np.float32)
    d[100:400, 200:280] = 5.0
    d[80:440, 235:335] = 2.0                   # painted last: it is in front
    return d


def kpts_at(*points, conf=0.9):
    k = np.zeros((17, 3), np.float32)
    for j, (x, y) in zip(TORSO, points):
        k[j] = (x, y, conf)
    return k


def test_partly_hidden_person_keeps_its_own_depth():
    """The detector puts 3 of the target's 4 torso keypoints on the crosser's body: without
    occlusion handling the median of its samples is the crosser's 2 m."""
    target = kpts_at((215, 150), (250, 150), (245, 260), (260, 260))
    crosser = kpts_at((255, 140), (315, 140), (260, 280), (310, 280))
    boxes = np.array([TARGET_BOX, CROSSER_BOX])
    xyz = person_xyz(boxes, np.stack([target, crosser]), occlusion_scene(), K)
    assert xyz[0, 2] == pytest.approx(5.0)
    assert xyz[1, 2] == pytest.approx(2.0)       # the occluder keeps its pixels, overlap included
    # Its keypoints still place it (the pose model's joints, hidden or not): x is their mean at 5 m.
    assert xyz[0, 0] == pytest.approx((np.mean([215, 250, 245, 260]) - 320) * 5.0 / 500)
    # Row order does not matter.
    swapped = person_xyz(boxes[::-1], np.stack([crosser, target]), occlusion_scene(), K)
    np.testing.assert_allclose(swapped[::-1], xyz)
    # Alone (the crosser undetected) nothing says who hides whom: the plain median.
    assert person_xyz(boxes[:1], target[None], occlusion_scene(), K)[0, 2] == pytest.approx(2.0)


def test_box_fallback_leaves_the_occluders_pixels_out():
    d = occlusion_scene()
    boxes = np.array([TARGET_BOX, CROSSER_BOX])
    # No keypoints: the target's central region (228-252 x 205-295) is mostly the crosser's.
    xyz = person_xyz(boxes, None, d, K)
    assert xyz[0, 2] == pytest.approx(5.0) and xyz[1, 2] == pytest.approx(2.0)


def test_person_hidden_but_for_the_occluders_pixels_is_nan_never_the_occluders_depth():
    d = occlusion_scene()
    d[100:400, 200:235] = 0.0                   # the target's visible strip has no reading
    target = kpts_at((250, 150), (270, 150), (250, 260), (270, 260))
    crosser = kpts_at((255, 140), (315, 140), (260, 280), (310, 280))
    xyz = person_xyz(np.array([TARGET_BOX, CROSSER_BOX]), np.stack([target, crosser]), d, K)
    assert xyz[1, 2] == pytest.approx(2.0)
    assert not (xyz[0, 2] == pytest.approx(2.0))
    # Its exclusive pixels read nothing, so it is measured on all of them (the crosser's 2 m):
    # a tie with the crosser, who was measured on its own pixels and keeps the overlap.
    assert np.isnan(xyz[0]).all()
    # Even as the more confident detection it does not win the tie: its depth was not its own.
    xyz = person_xyz(np.array([TARGET_BOX, CROSSER_BOX]), np.stack([target, crosser]), d, K,
                     scores=np.array([0.9, 0.5]))
    assert np.isnan(xyz[0]).all() and xyz[1, 2] == pytest.approx(2.0)


def test_duplicate_detections_of_one_person_the_most_confident_keeps_the_depth():
    """The defect of the benchmark scene eth following at 960 (frame 18): three detections of
    one person at 5.4 m (scores 0.77 / 0.40 / 0.27) cover each other's keypoints; at one depth
    each was the others' occluder and none kept a pixel."""
    d = np.full((480, 640), 9.0, np.float32)
    d[130:260, 428:482] = 5.4
    boxes = np.array([[429.0, 135, 481, 254], [428, 134, 455, 241], [443, 134, 478, 251]])
    kp = np.stack([kpts_at((440, 160), (468, 160), (445, 200), (465, 200))] * 3)
    xyz = person_xyz(boxes, kp, d, K, scores=np.array([0.77, 0.40, 0.27]))
    assert xyz[0, 2] == pytest.approx(5.4)
    assert np.isnan(xyz[1:]).all()                 # the fragments are left without the shared pixels
    assert np.isnan(person_xyz(boxes, kp, d, K)).all()   # no scores: no tie is settled
    with pytest.raises(ValueError, match="scores"):
        person_xyz(boxes, kp, d, K, scores=np.array([0.5]))


def test_nearer_person_inside_a_farther_persons_box_keeps_its_depth():
    """A child (1.5 m) in front of an adult (3 m) whose box holds the child's entirely."""
    d = np.full((480, 640), 9.0, np.float32)
    d[60:460, 180:340] = 3.0
    d[250:450, 230:290] = 1.5
    adult = kpts_at((200, 120), (320, 120), (205, 300), (315, 300))
    child = kpts_at((240, 280), (280, 280), (245, 360), (275, 360))
    boxes = np.array([[180.0, 60.0, 340.0, 460.0], [230.0, 250.0, 290.0, 450.0]])
    xyz = person_xyz(boxes, np.stack([adult, child]), d, K)
    assert xyz[0, 2] == pytest.approx(3.0) and xyz[1, 2] == pytest.approx(1.5)
    # Without keypoints the adult's central region is the child's: its own pixels around it are used.
    xyz = person_xyz(boxes, None, d, K)
    assert xyz[0, 2] == pytest.approx(3.0) and xyz[1, 2] == pytest.approx(1.5)
