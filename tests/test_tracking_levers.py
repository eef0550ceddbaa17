"""The later trackers' levers in bytetrack (unit tier, no models): Hybrid-SORT's height IoU,
StrongSORT's NSA measurement noise, OC-SORT's re-update after a miss (ORU) and its
direction consistency (OCM)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from edge_app.tracking import make_tracker
from edge_app.tracking import observation_centric as oc
from edge_app.tracking.assignment import height_iou_matrix, iou_matrix
from edge_app.tracking.settings import TrackingSettings
from edge_app.tracking.xyah_filter import XyahFilter
from edge_app.types import Detections


def box(cx, cy, w=100.0, h=200.0):
    return [cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]


def bytetrack(**kw) -> TrackingSettings:
    s = TrackingSettings(tracker="bytetrack")
    return dataclasses.replace(s, bytetrack=dataclasses.replace(s.bytetrack, **kw))


def test_height_iou_is_the_overlap_of_the_vertical_extents():
    a = np.array([[0.0, 0.0, 10.0, 10.0]])
    b = np.array([[5.0, 5.0, 15.0, 15.0],      # rows 5-10 of 0-15: 1/3
                  [100.0, 0.0, 110.0, 10.0],   # same rows, far to the side: 1 (IoU 0)
                  [0.0, 20.0, 10.0, 30.0],     # below: 0
                  [0.0, 2.0, 10.0, 8.0]])      # inside: 6/10
    assert height_iou_matrix(a, b) == pytest.approx(np.array([[1 / 3, 1.0, 0.0, 0.6]]))
    assert (height_iou_matrix(a, b) * iou_matrix(a, b))[0, 1] == 0.0
    assert height_iou_matrix(a, np.zeros((0, 4))).shape == (1, 0)


def test_height_modulated_iou_refuses_a_box_of_another_height_that_iou_accepts():
    """A person standing still (200 px tall), then a box 2.5x as tall at the same place (a
    nearer person) scored 0.8: IoU 0.4 (fused 0.32, above the 0.2 gate) continues the track
    with it; HMIoU 0.16 (fused 0.13) does not, and 0.8 is too weak to start a track."""
    tall = box(300, 450, h=500)

    def run(kind):
        tr = make_tracker(bytetrack(iou_kind=kind, new_track_threshold=0.85))
        out = []
        for f in range(8):
            b = np.array([box(300, 300) if f < 5 else tall], np.float32)
            sc = np.array([0.9 if f < 5 else 0.8], np.float32)
            out.append({t.id for t in tr.update(Detections(b, sc, None, None, None, f))})
        return out
    a, b = np.array([box(300, 300)]), np.array([tall])
    assert iou_matrix(a, b)[0, 0] == pytest.approx(0.4) and height_iou_matrix(a, b)[0, 0] == pytest.approx(0.4)
    assert run("iou")[5:] == [{1}, {1}, {1}]
    assert run("height_modulated")[5:] == [set(), set(), set()]


def test_nsa_noise_lets_a_confident_box_correct_the_filter_more():
    f = XyahFilter(1 / 20, 1 / 160)
    mean, cov = f.initiate(np.array([[100.0, 100.0, 0.5, 200.0]]))
    mean, cov = f.predict(mean, cov)
    z = np.array([[120.0, 100.0, 0.5, 200.0]])
    plain, _ = f.update(mean, cov, z)
    same, _ = f.update(mean, cov, z, np.array([1.0]))
    confident, _ = f.update(mean, cov, z, np.array([0.05]))   # score 0.95
    assert same == pytest.approx(plain)
    assert 100.0 < plain[0, 0] < confident[0, 0] < 120.0
    assert 120.0 - confident[0, 0] < 0.3 * (120.0 - plain[0, 0])


def test_reupdate_after_a_miss_refilters_from_the_last_observation():
    """A person walks right at 12 px/frame, is missed 3 frames and slows to 3 px/frame
    meanwhile. When re-found (same id), the track's state is the filter re-run from the state
    saved at its last observation along the straight path to the new box (ORU), not the plain
    update of the coasted prediction; without the setting no observation is kept."""
    xs = [100 + 12 * f for f in range(8)] + [None] * 3 + [184 + 12 + 3 * k for k in range(4, 7)]

    def frame(f):
        b = np.zeros((0, 4), np.float32) if xs[f] is None else np.array([box(xs[f], 300)], np.float32)
        return Detections(b, np.full(len(b), 0.9, np.float32), None, None, None, f)

    tr = make_tracker(bytetrack(reupdate_after_miss=True))
    plain = make_tracker(bytetrack())
    for f in range(11):
        tr.update(frame(f))
        plain.update(frame(f))
    rec = tr._store.records[0]
    saved = dataclasses.replace(rec.observations)
    assert saved.frame == 8 and plain._store.records[0].observations is None
    out, out_plain = tr.update(frame(11)), plain.update(frame(11))
    assert [t.id for t in out] == [t.id for t in out_plain] == [1]
    z = np.array([xs[11], 300.0, 0.5, 200.0])
    want, _ = oc.reupdate(tr.filter, saved, 4, z)
    assert tr._store.mean[0] == pytest.approx(want)
    assert np.abs(plain._store.mean[0] - want).max() > 1e-2
    assert tr._store.records[0].observations.frame == 12


def test_reupdate_runs_the_filter_along_the_straight_virtual_path():
    f = XyahFilter(1 / 20, 1 / 160)
    z0 = np.array([100.0, 300.0, 0.5, 200.0])
    mean, cov = f.initiate(z0[None])
    obs = oc.first_observation(1, z0, mean[0], cov[0])
    z = np.array([140.0, 300.0, 0.5, 200.0])     # 4 frames later, 10 px/frame
    m, c = oc.reupdate(f, obs, 4, z)
    step = (mean, cov)
    for k in range(1, 5):
        step = f.update(*f.predict(*step), (z0 + (z - z0) * k / 4)[None])
    assert m == pytest.approx(step[0][0]) and c == pytest.approx(step[1][0])
    assert 138.0 < m[0] < 141.0 and m[4] > 5.0


def test_direction_consistency_is_half_ahead_minus_half_behind_and_zero_without_history():
    z = lambda x, y: np.array([x, y, 0.5, 200.0])  # noqa: E731
    obs = oc.first_observation(1, z(100, 100), np.zeros(8), np.eye(8))
    lone = oc.first_observation(3, z(0, 0), np.zeros(8), np.eye(8))
    obs.observe(2, z(110, 100), np.zeros(8), np.eye(8))
    obs.observe(3, z(120, 100), np.zeros(8), np.eye(8))     # moving right
    dets = np.array([[200.0, 100.0], [0.0, 100.0], [100.0, 300.0], [200.0, 0.0]])
    # delta 2: the direction is taken from frame 1 (x 100) to the last (x 120)
    term = oc.direction_consistency([obs, lone, None], dets, delta=2)
    assert term[0] == pytest.approx([0.5, -0.5, 0.0, 0.25])
    assert term[1:] == pytest.approx(np.zeros((2, 4)))
    # delta 1 looks back only to frame 2; a history older than delta is not used
    assert oc.direction_consistency([obs], dets, delta=1)[0, 3] == pytest.approx(0.5 - np.arctan(100 / 90) / np.pi)
