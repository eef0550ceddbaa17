"""The target's birth hint (issue 15, lane 15i): while the target is missing, the tracker may
start a track from a detection its birth rule (the appearance tracker's ``birth_quantile``)
refuses, but only where the target could be (reid.birth_hint); without a target nothing
changes, and a replay whose tracks depend on the target never uses shared tracks."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from edge_app.config import config_from_dict
from edge_app.reid.birth_hint import birth_hint
from edge_app.reid.settings import ReIDSettings, TargetSettings
from edge_app.reid.target import LOST, TargetStateMachine
from edge_app.runtime.perception import Perception, track_frame
from edge_app.tracking import make_tracker
from edge_app.tracking.birth_hint import BirthHint
from edge_app.types import Detections, Frame, TargetState, Track

IMG = (480, 640, 3)


def _box(cx, foot_y=340.0, h=240.0, w=60.0):
    return [cx - w / 2, foot_y - h, cx + w / 2, foot_y]


def _dets(k, boxes, scores, emb):
    return Detections(np.array(boxes, np.float32).reshape(-1, 4), np.array(scores, np.float32), None, None,
                      np.array(emb, np.float32).reshape(len(boxes), -1), k)


def test_the_hint_admits_foot_points_within_its_reach_in_metres_of_box_height():
    # 240 px tall boxes, people 1.7 m tall: 141 px per metre; reach 1 m around (300, 340)
    h = BirthHint(foot=(300.0, 340.0), height_px=240.0, reach_m=1.0, person_height_m=1.7)
    got = h.admits(np.array([_box(300 + 130), _box(300 + 150), _box(300, foot_y=340 + 100), _box(300 - 150)]))
    assert got.tolist() == [True, False, True, False]
    # a box half as tall counts half as many pixels per metre (of the two boxes' mean height)
    small = np.array([_box(300 + 100, h=120.0)])   # (240 + 120) / 2 / 1.7 = 106 px per m
    assert h.admits(small).tolist() == [True]
    assert BirthHint((300.0, 340.0), 240.0, 0.6, 1.7).admits(small).tolist() == [False]


def _quantile_tracker():
    from edge_app.tracking.settings import TrackingSettings

    s = TrackingSettings(tracker="appearance")
    s = dataclasses.replace(s, appearance=dataclasses.replace(s.appearance, birth_quantile=0.5, birth_min_count=3,
                                                              n_init=1, frame_period_s=0.2))
    return make_tracker(s)


def test_a_low_scored_detection_starts_a_track_only_inside_the_birth_hint():
    """A person at 0.9 from frame 0; from frame 10 two people at 0.2 (below the 0.5 quantile of
    the scores seen): without a hint neither starts a track, with a hint around the left one
    only that one does (and the hint changes nothing for the high-scored person)."""
    rng = np.random.default_rng(0)
    looks = rng.normal(size=(3, 8)).astype(np.float32)
    looks /= np.linalg.norm(looks, axis=1, keepdims=True)

    def frame(k):
        boxes, scores, emb = [_box(500)], [0.9], [looks[0]]
        if k >= 10:
            boxes += [_box(100), _box(300)]
            scores += [0.2, 0.2]
            emb += [looks[1], looks[2]]
        return _dets(k, boxes, scores, emb)

    hint = BirthHint(foot=(110.0, 340.0), height_px=240.0, reach_m=0.5, person_height_m=1.7)
    plain, hinted = _quantile_tracker(), _quantile_tracker()
    seen_plain = [sorted(t.det_index for t in plain.update(frame(k))) for k in range(16)]
    seen_hinted = [sorted(t.det_index for t in hinted.update(frame(k), birth_hint=hint if k >= 10 else None))
                   for k in range(16)]
    assert all(r == [0] for r in seen_plain), seen_plain
    assert seen_hinted[:10] == [[0]] * 10 and all(r == [0, 1] for r in seen_hinted[10:]), seen_hinted


def _machine(**target):
    return TargetStateMachine(ReIDSettings(target=TargetSettings(**target)), track_lifetime_s=3.0)


def _track(i, cx, det=0):
    return Track(id=i, box=np.array(_box(cx), np.float64), score=0.9, det_index=det)


def _seen_then_missing(m, cx=300.0, frames_missing=7):   # 1.4 s: past the 1 s grace
    a = _track(1, cx)
    m.select(1, [a])
    for k in range(3):
        m.step([a], IMG, False, t=0.2 * k)
    for k in range(frames_missing):
        m.step([], IMG, False, t=0.2 * (3 + k))
    return 0.2 * (3 + frames_missing)


def test_the_machine_hints_only_while_the_target_is_lost_and_only_around_its_last_sighting():
    m = _machine(lost_after_s=0.2, birth_hint_max_m=5.0)
    assert birth_hint(m, 0.0, IMG) is None                     # no target
    a = _track(1, 300)
    m.select(1, [a])
    m.step([a], IMG, False, t=0.0)
    assert birth_hint(m, 0.2, IMG) is None                     # seen in the last step
    m.step([], IMG, False, t=0.2)
    assert m.state != LOST and birth_hint(m, 0.4, IMG) is None  # the grace: its own track goes on
    m.step([], IMG, False, t=0.4)
    assert m.state == LOST
    h = birth_hint(m, 0.6, IMG)
    assert h is not None and h.foot == (300.0, 340.0) and h.height_px == 240.0
    ts = m.settings.target
    assert h.reach_m == pytest.approx(ts.gate_margin_m + ts.max_speed_mps * 0.6)   # the plausibility reach
    assert h.admits(np.array([_box(300 + 200)])).tolist() == [True]
    assert h.admits(np.array([_box(300 + 400)])).tolist() == [False]
    m = _machine()
    t = _seen_then_missing(m)
    later = birth_hint(m, t + 30.0, IMG)                       # lost for long: at most birth_hint_max_m (1.5)
    assert later.reach_m == pytest.approx(1.5)
    assert later.admits(np.array([_box(300 + 200), _box(300 + 230)])).tolist() == [True, False]
    m.step([_track(1, 300)], IMG, False, t=t + 0.2)            # back on its own track: no hint
    assert birth_hint(m, t + 0.4, IMG) is None


def test_no_hint_after_the_target_was_last_seen_at_the_border_or_with_the_rule_off():
    m = _machine()
    t = _seen_then_missing(m, cx=20.0)                          # its box touches the left border
    assert birth_hint(m, t, IMG) is None
    m = _machine(model_after_exit=True)
    assert birth_hint(m, _seen_then_missing(m, cx=20.0), IMG) is not None
    m = _machine(birth_hint=False)
    assert birth_hint(m, _seen_then_missing(m), IMG) is None


class _Recorder:
    uses_birth_hint = True

    def __init__(self):
        self.hints = []

    def update(self, detections, frame=None, birth_hint=None):
        self.hints.append(birth_hint)
        return []


class _Target:
    def __init__(self, hint):
        self.hint = hint
        self.asked = []

    def birth_hint(self, t, shape):
        self.asked.append((t, tuple(shape)))
        return self.hint

    def update(self, frame, tracks, **kw):
        return TargetState()


class _NoDetector:
    def detect(self, bgr, index):
        return Detections(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), None, None, None, index)


def test_the_perception_step_gives_the_tracker_the_target_stages_hint():
    hint = BirthHint((1.0, 2.0), 10.0, 1.0, 1.7)
    tracker, target = _Recorder(), _Target(hint)
    frame = Frame(index=4, t=0.8, bgr=np.zeros(IMG, np.uint8))
    Perception(_NoDetector(), tracker=tracker, target=target).step(frame)
    assert tracker.hints == [hint] and target.asked == [(0.8, IMG)]
    # a tracker that takes no hint is called as before, and the target is not asked
    class Plain:
        def update(self, detections, frame=None):
            return []
    asked = _Target(hint)
    assert track_frame(Plain(), _NoDetector().detect(None, 0), frame, asked) == [] and asked.asked == []


def test_a_replay_whose_tracks_depend_on_the_target_refuses_shared_tracks():
    from edge_app.runtime.target_replay import replay_identity, tracks_depend_on_target

    cfg = config_from_dict({"tracking": {"tracker": "appearance"}})
    assert tracks_depend_on_target(cfg)
    with pytest.raises(ValueError, match="birth hint"):
        replay_identity([{"frame": 0}], {}, 1, 7.0, cfg, tracked=[[]])
    off = config_from_dict({"tracking": {"tracker": "appearance"}, "reid": {"target": {"birth_hint": False}}})
    assert not tracks_depend_on_target(off)
    assert not tracks_depend_on_target(config_from_dict({"tracking": {"tracker": "sort"}}))


def _scene():
    """Loop frames at 5 Hz: gt 1 stands at x 300 (frames 0-9), hidden 4 s (the tracker's max age
    here is 1 s), back at the same spot from frame 30 with detection scores of 0.2; gt 2 and gt 4
    at 0.9 throughout (so 0.2 is below the 0.3 quantile of the scores seen); from frame 30 a
    stranger (gt 3) at 0.2 too, 250 px (2.8 m) away."""
    rng = np.random.default_rng(3)
    looks = {k: (v := rng.normal(size=16)) / np.linalg.norm(v) for k in (1, 2, 3, 4)}
    box = {1: [275, 200, 325, 350], 2: [40, 200, 90, 350], 3: [525, 200, 575, 350], 4: [150, 50, 200, 200]}
    perceived, gt = [], {}
    for f in range(40):
        who = [2, 4] + ([1] if f < 10 or f >= 30 else []) + ([3] if f >= 30 else [])
        scores = [0.9 if k in (2, 4) or f < 10 else 0.2 for k in who]
        n = len(who)
        perceived.append({"frame": f, "shape": (480, 640, 3), "boxes": np.array([box[k] for k in who], np.float32),
                          "scores": np.array(scores, np.float32), "keypoints": np.zeros((n, 17, 3), np.float32),
                          "embeddings": np.array([looks[k] for k in who], np.float32),
                          "maps": np.stack([np.full((8, 4, 2), 1.0 + k, np.float32) for k in who])})
        gt[f + 1] = {k: np.array(box[k], float) for k in who}
    return perceived, gt, box


def _tracked_on(outcomes, b) -> list:
    from edge_app.tracking.assignment import iou_matrix

    return [o.frame for o in outcomes if o.tracks and iou_matrix(np.array([b], float),
                                                                   np.array(list(o.tracks.values()))).max() >= 0.5]


@pytest.mark.parametrize("on", [True, False])
def test_the_replay_gives_the_lost_targets_low_scored_return_a_track_and_no_one_else(on):
    """End to end through the replay (the live step's order: tracker with the target stage's
    hint, then the target stage): with the hint, gt 1's return at 0.2 gets a track within the
    tracker's n_init (3) frames, the stranger at 0.2 outside the reach none; without it neither."""
    from edge_app.config import load_config
    from edge_app.runtime.target_replay import replay_identity

    cfg = load_config(None, {"tracking": {"tracker": "appearance", "appearance": {
        "birth_quantile": 0.3, "birth_min_count": 5, "max_age_s": 1.0, "frame_period_s": 0.2}},
        "reid": {"target": {"birth_hint": on}}})
    perceived, gt, box = _scene()
    outcomes, extra = replay_identity(perceived, gt, 1, 5.0, cfg)
    assert extra["selected_gt_frame"] == 3   # reported once confirmed (n_init 3)
    assert [f for f in _tracked_on(outcomes, box[1]) if f >= 30] == (list(range(32, 40)) if on else [])
    assert _tracked_on(outcomes, box[3]) == []
    assert outcomes[25].state == "lost"
