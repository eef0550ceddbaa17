"""Target state machine (transitions, exclusion list, selection errors, reset) and the
TargetReID facade with its two worker threads on synthetic feature maps."""
import time

import numpy as np
import pytest

from edge_app.config import config_from_dict
from edge_app.reid.settings import ReIDSettings, SelectionSettings, TargetSettings
from edge_app.reid.target import (LOST, NONE, REIDENTIFIED, TRACKING, TargetSelectionError,
                                  TargetStateMachine)
from edge_app.types import Frame, Track

IMG = (480, 640, 3)
# OCBP's own decision: the evidence checks, the motion handover and the grace period off
OCBP_ONLY = {"plausibility": False, "calibration": False, "handover_s": 0.0, "link_s": 0.0, "lost_after_s": 0.0,
             "track_min_frames": 1, "track_high_share": 0.0, "model_after_exit": True}


def track(i, x=100.0, det=0, xyz=None):
    return Track(id=i, box=np.array([x, 100.0, x + 60.0, 340.0]), score=0.9, det_index=det,
                 xyz=None if xyz is None else np.array(xyz))


def test_transitions_and_exclusion_list():
    sm = TargetStateMachine(ReIDSettings(target=TargetSettings(confirm_frames=2, **OCBP_ONLY)))
    a, b, c = track(1, 50, 0), track(2, 200, 1), track(3, 400, 2)
    assert sm.step([a, b], IMG, False).sample is None and sm.state == NONE
    sm.select(1, [a, b])
    assert sm.state == TRACKING and sm.generation == 1
    samples = [sm.step([a, b, c], IMG, False).sample for _ in range(4)]
    assert samples == [(1, True), (2, False), (1, True), (3, False)]   # alternate, negatives round robin
    assert sm.excluded == {2, 3}
    plan = sm.step([b, c], IMG, model_ready=True)                       # target gone
    assert sm.state == LOST and plan.candidates == [] and plan.sample is None  # both excluded
    d = track(7, 300, 2)
    plan = sm.step([b, c, d], IMG, model_ready=False)
    assert plan.candidates == []                                         # model not ready: no re-ID
    plan = sm.step([b, c, d], IMG, model_ready=True)
    assert plan.candidates == [7]
    sm.apply_scores(sm.generation, {7: 0.95, 2: 0.99}, [b, c, d])       # 2 is excluded
    assert sm.state == LOST
    sm.apply_scores(sm.generation, {7: 0.5}, [b, c, d])                 # streak broken
    sm.apply_scores(sm.generation, {7: 0.9}, [b, c, d])
    assert sm.state == LOST
    sm.apply_scores(sm.generation - 1, {7: 0.9}, [b, c, d])             # stale generation ignored
    assert sm.state == LOST
    sm.apply_scores(sm.generation, {7: 0.91}, [b, c, d])
    assert sm.state == REIDENTIFIED and sm.target_id == 7 and sm.score == pytest.approx(0.91)
    assert sm.step([b, d], IMG, True).sample in [(7, True), (2, False)]


def test_same_id_back_after_coasting_is_tracking_again():
    sm = TargetStateMachine(ReIDSettings())
    a = track(1)
    sm.select(1, [a])
    sm.step([a], IMG, False)
    coasting = track(1, det=None)
    sm.step([coasting], IMG, True)
    assert sm.state == LOST
    assert sm.step([a], IMG, True).sample == (1, False) or sm.state == TRACKING
    assert sm.state == TRACKING


def test_unknown_id_is_a_clear_error_and_changes_nothing():
    sm = TargetStateMachine(ReIDSettings())
    a, b = track(1), track(2, 200, 1)
    sm.select(1, [a, b])
    sm.step([a, b], IMG, False)
    sm.step([a, b], IMG, False)
    with pytest.raises(TargetSelectionError, match=r"target id 9 .*current ids: \[1, 2\]"):
        sm.select(9, [a, b])
    assert sm.target_id == 1 and sm.excluded == {2} and sm.generation == 1


def test_changing_the_target_resets_everything():
    sm = TargetStateMachine(ReIDSettings())
    a, b = track(1), track(2, 200, 1)
    sm.select(1, [a, b])
    for _ in range(3):
        sm.step([a, b], IMG, False)
    sm.select(2, [a, b])
    assert sm.generation == 2 and sm.excluded == set() and sm.state == TRACKING
    assert sm.step([a, b], IMG, False).sample == (2, True)
    sm.select(None, [a, b])
    assert sm.state == NONE and sm.target_id is None and sm.step([a, b], IMG, False).sample is None


def test_nearest_centre_selection_within_radius():
    s = ReIDSettings(selection=SelectionSettings(mode="nearest_center", radius_m=3.0))
    sm = TargetStateMachine(s)
    far_centre = track(1, 290, 0, xyz=[0.0, 0.0, 6.0])   # at the centre but 6 m away
    near_side = track(2, 20, 1, xyz=[-1.0, 0.0, 2.0])
    near_mid = track(3, 200, 2, xyz=[0.3, 0.0, 2.5])
    sm.step([far_centre, near_side, near_mid], IMG, False)
    assert sm.target_id == 3 and sm.state == TRACKING
    s2 = ReIDSettings(selection=SelectionSettings(mode="id", track_id=5))
    sm2 = TargetStateMachine(s2)
    sm2.step([track(1)], IMG, False)
    assert sm2.state == NONE
    sm2.step([track(1), track(5, 300, 1)], IMG, False)
    assert sm2.target_id == 5


def test_selection_radius_is_measured_from_the_camera_when_tracks_are_in_the_map():
    """The loop gives the machine map-frame positions (a robot 10 m from the map origin):
    the selection radius still measures the camera's distance to each person."""
    sm = TargetStateMachine(ReIDSettings(selection=SelectionSettings(mode="nearest_center", radius_m=3.0)))
    cam = [track(1, 290, 0, xyz=[0.0, 0.0, 2.0])]
    in_map = [track(1, 290, 0, xyz=[12.0, 0.0, 0.0])]
    sm.step(in_map, IMG, False, camera_tracks=cam)
    assert sm.target_id == 1 and sm.state == TRACKING


def test_unconfirmed_tracks_reported_at_the_start_are_selectable():
    """SORT reports every matched track during its first min_hits frames (confirmed=False):
    the target is chosen on the first frame, not after min_hits."""
    sm = TargetStateMachine(ReIDSettings(selection=SelectionSettings(mode="nearest_center", radius_m=3.0)))
    early = Track(id=1, box=np.array([290.0, 100.0, 350.0, 340.0]), score=0.9, det_index=0,
                  xyz=np.array([0.0, 0.0, 2.0]), confirmed=False)
    plan = sm.step([early], IMG, False)
    assert sm.target_id == 1 and sm.state == TRACKING and plan.sample == (1, True)
    coasting = Track(id=1, box=early.box, score=0.9, det_index=None, confirmed=True)
    sm.step([coasting], IMG, False)
    assert sm.state == LOST                     # not matched this frame: not visible


def test_one_score_above_delta_reidentifies_with_ocbps_decision():
    """OCBP: a candidate whose score exceeds delta_ReID becomes the target (one frame)."""
    s = ReIDSettings(target=TargetSettings(confirm_frames=1, **OCBP_ONLY))
    sm = TargetStateMachine(s)
    a, b = track(1, 50, 0), track(2, 300, 1)
    sm.select(1, [a, b])
    sm.step([a, b], IMG, False)
    c = track(3, 400, 1)
    assert sm.step([b, c], IMG, True).candidates == [3]
    sm.apply_scores(sm.generation, {3: s.target.delta_reid}, [b, c])   # not above: no
    assert sm.state == LOST
    sm.apply_scores(sm.generation, {3: s.target.delta_reid + 0.01}, [b, c])
    assert sm.state == REIDENTIFIED and sm.target_id == 3


# ---------------------------------------------------------------- the facade + workers

def facade_cfg(**reid):
    base = {"target": {"min_train_steps": 30, "min_positives": 2, "confirm_frames": 2, **OCBP_ONLY},
            "workers": {"max_train_hz": 2000.0, "train_steps_per_sample": 10},
            "model": {"d_model": 32}}
    base.update(reid)
    return config_from_dict({"reid": base})


C, GH, GW = 32, 8, 4


def appearance(rng, base):
    return (base + rng.normal(0, 0.05, base.shape)).astype(np.float32)


def run_frames(reid, rng, frames, tracks_of, maps_of, t0=0):
    state = None
    for k in range(frames):
        tr = tracks_of(k)
        fm = maps_of(k, tr)
        state = reid.update(Frame(t0 + k, (t0 + k) * 0.2, np.zeros(IMG, np.uint8)), tr, fm)
        time.sleep(0.01)
    return state


def test_facade_reidentifies_the_target_and_never_an_excluded_person():
    from edge_app.runtime.reid_workers import TargetReID

    rng = np.random.default_rng(0)
    look = {name: rng.normal(0, 1, (C, GH, GW)) for name in ("target", "other", "new")}
    reid = TargetReID(facade_cfg(), embedder=None, models_dir=None)
    try:
        a, b = track(1, 50, 0), track(2, 300, 1)
        maps = lambda k, tr: np.stack([appearance(rng, look["target"]), appearance(rng, look["other"])])
        run_frames(reid, rng, 1, lambda k: [a, b], maps)
        with pytest.raises(TargetSelectionError):
            reid.select(42)
        reid.select(1)
        st = run_frames(reid, rng, 30, lambda k: [a, b], maps)
        assert st.state == TRACKING and st.id == 1
        deadline = time.monotonic() + 10
        while not reid.model_ready() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert reid.model_ready()
        # target leaves; person 2 (excluded, looks like "other") stays; then two new ids:
        # 5 looks like a stranger, 6 looks like the target
        c, d = track(5, 200, 1), track(6, 400, 2)
        maps2 = lambda k, tr: np.stack([appearance(rng, look["other"]), appearance(rng, look["new"]),
                                        appearance(rng, look["target"])])
        states = []
        for k in range(60):
            st = run_frames(reid, rng, 1, lambda _: [b, c, d], maps2, t0=100 + k)
            states.append((st.state, st.id))
            if st.state == REIDENTIFIED:
                break
        assert ("lost", None) in states
        assert st.state == REIDENTIFIED and st.id == 6 and st.score > 0.8, states[-5:]
        s = reid.stats()
        assert s["excluded"] == [2, 5] and s["reidentifications"] == 1  # 5 seen beside the new target
        assert s["train_ms"]["n"] > 0 and s["reid_ms"]["n"] > 0 and not s["degraded"]
    finally:
        reid.close()
    assert not reid.trainer_worker.alive and not reid.scorer_worker.alive


def test_nonfinite_feature_maps_are_dropped_and_counted():
    from edge_app.runtime.reid_workers import TargetReID

    reid = TargetReID(facade_cfg(), embedder=None, models_dir=None)
    try:
        a = track(1)
        bad = np.full((1, C, GH, GW), np.nan, np.float32)
        reid.update(Frame(0, 0.0, np.zeros(IMG, np.uint8)), [a], bad)
        reid.select(1)
        for k in range(3):
            reid.update(Frame(k + 1, 0.2 * (k + 1), np.zeros(IMG, np.uint8)), [a], bad)
        deadline = time.monotonic() + 3
        while reid.stats()["counters"].get("samples_dropped_nonfinite", 0) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        s = reid.stats()
        assert s["counters"]["samples_dropped_nonfinite"] >= 2 and s["train_status"]["positives"] == 0
        assert not reid.model_ready()
    finally:
        reid.close()


def test_dead_worker_is_restarted_and_reported_degraded(monkeypatch):
    from edge_app.runtime import reid_workers as rw

    cfg = facade_cfg(workers={"restart_backoff_s": 0.05})
    reid = rw.TargetReID(cfg, embedder=None, models_dir=None)
    try:
        calls = {"n": 0}
        original = reid._parts

        def boom(job):
            calls["n"] += 1
            if calls["n"] == 1:
                raise RuntimeError("injected failure")
            return original(job)

        reid._parts = boom
        rng = np.random.default_rng(0)
        a = track(1)
        fm = lambda: rng.normal(0, 1, (1, C, GH, GW)).astype(np.float32)
        reid.update(Frame(0, 0.0, np.zeros(IMG, np.uint8)), [a], fm())
        reid.select(1)
        reid.update(Frame(1, 0.2, np.zeros(IMG, np.uint8)), [a], fm())
        deadline = time.monotonic() + 3
        while reid.trainer_worker.alive and time.monotonic() < deadline:
            time.sleep(0.01)
        s = reid.stats()
        assert s["degraded"] and "injected failure" in s["workers"]["reid-train"]["last_error"]
        st = reid.update(Frame(2, 0.4, np.zeros(IMG, np.uint8)), [a], fm())
        assert st.id == 1 and st.state == TRACKING       # the target is kept meanwhile
        deadline = time.monotonic() + 3
        k = 3
        while not reid.trainer_worker.alive and time.monotonic() < deadline:
            reid.update(Frame(k, 0.2 * k, np.zeros(IMG, np.uint8)), [a], fm())
            k += 1
            time.sleep(0.02)
        s = reid.stats()
        assert not s["degraded"] and s["workers"]["reid-train"]["restarts"] == 1
    finally:
        reid.close()


# ---------------------------------------------------------------- review bugs (issue 15)

def plain(**kw):
    """OCBP's decision alone (the evidence checks off), one score above delta_reid."""
    base = dict(confirm_frames=1, **OCBP_ONLY)
    base.update(kw)
    return ReIDSettings(target=TargetSettings(**base))


def test_late_result_does_not_replace_a_target_that_is_back():
    """A result scored while the target was lost arrives in the frame the target is back:
    it must not switch the target (and then exclude the true one for good)."""
    sm = TargetStateMachine(plain())
    a, b, c = track(1, 50, 0), track(2, 200, 1), track(3, 400, 2)
    sm.select(1, [a, b])
    sm.step([a, b], IMG, False)
    assert sm.step([b, c], IMG, True).candidates == [3]      # target gone: 3 is scored
    sm.apply_scores(sm.generation, {3: 0.99}, [a, b, c])      # the result lands with 1 back
    sm.step([a, b, c], IMG, True)
    assert sm.target_id == 1 and sm.state == TRACKING and 1 not in sm.excluded and sm.reidentifications == 0


def test_excluded_candidate_is_never_chosen_even_with_one_frame_confirmation():
    sm = TargetStateMachine(plain())
    a, b = track(1, 50, 0), track(2, 200, 1)
    sm.select(1, [a, b])
    sm.step([a, b], IMG, False)
    sm.step([b], IMG, True)
    assert sm.state == LOST and sm.excluded == {2}
    sm.apply_scores(sm.generation, {2: 0.99}, [b])            # e.g. scored before it was excluded
    assert sm.state == LOST and sm.target_id == 1 and sm.rejected == {"excluded": 1}


def test_exclusion_list_and_negative_turns_stay_bounded_for_a_long_lived_target():
    sm = TargetStateMachine(plain(max_excluded=16))
    a = track(1, 50, 0)
    sm.select(1, [a])
    for k in range(2000):                   # a new passer-by every frame, two in view at once
        people = [a, track(100 + k, 200, 1), track(101 + k, 300, 2)]
        sm.step(people, IMG, False)
        assert len(sm.excluded) <= 16 and len(sm._negative_turn) <= 2
    assert {2099, 2100} <= sm.excluded      # the most recent ones are kept
    assert sm.target_id == 1 and sm.state == TRACKING


def test_worker_timings_carry_the_profile_columns_and_the_profile_formats():
    """`edge-app profile` read std/min/p99 of the re-ID and training stages (KeyError: 'std')."""
    from edge_app.runtime.entry import format_profile
    from edge_app.runtime.reid_workers import TargetReID

    reid = TargetReID(facade_cfg(), embedder=None, start=False)
    reid.train_ms.extend([2.0, 4.0, 6.0])
    reid.reid_ms.extend([10.0, 14.0])
    s = reid.stats()
    assert s["train_ms"]["std"] == pytest.approx(np.std([2.0, 4.0, 6.0]))
    assert s["train_ms"]["min"] == 2.0 and s["reid_ms"]["p99"] == pytest.approx(13.96)
    report = {"budget_ms": 200.0, "host": {}, "frames": 3, "warmup_frames": 0, "mode": "ordered",
              "source": {"name": "x"}, "sessions": [], "input_size": 640, "rate_hz": 5.0, "hz": 5.0,
              "stages": {"reid": s["reid_ms"], "train": s["train_ms"]}, "e2e_latency": {"n": 0},
              "deadline_misses": 0, "deadline_miss_rate": 0.0, "dropped_frames": 0, "rss_mb": 1.0}
    text = format_profile(report)
    row = next(line for line in text.splitlines() if line.startswith("train"))
    assert row.split()[1:6] == ["3", "4.00", "1.63", "2.00", "4.00"]


# ---------------------------------------------------------------- what a follow controller needs

def test_target_output_says_measured_or_predicted_since_when_and_the_generation():
    from edge_app.runtime.reid_workers import TargetReID

    cfg = facade_cfg(transform={"max_coast_s": 0.5})
    reid = TargetReID(cfg, embedder=None, start=False)
    img = np.zeros(IMG, np.uint8)
    maps = np.zeros((1, C, GH, GW), np.float32)
    a = track(1, xyz=[0.0, 0.0, 2.0])
    reid.update(Frame(0, 0.0, img), [a], maps)
    reid.select(1)
    s0 = reid.update(Frame(1, 0.2, img), [a], maps)
    assert s0.measured and s0.last_measured_t == 0.2 and s0.predicted_s == 0.0 and s0.generation == 1
    cov = np.array(s0.covariance_map)
    assert cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(cov) > 0)
    coast = Track(id=1, box=a.box, score=0.9, det_index=None)
    states = [reid.update(Frame(2 + k, 0.4 + 0.2 * k, img), [coast], None) for k in range(4)]
    assert [s.measured for s in states] == [False] * 4
    assert [s.last_measured_t for s in states] == [0.2] * 4
    assert states[0].predicted_s == pytest.approx(0.2) and states[1].predicted_s == pytest.approx(0.4)
    assert np.trace(states[1].covariance_map) > np.trace(s0.covariance_map)    # the prediction widens
    assert states[2].xyz_map is None and states[2].covariance_map is None      # 0.6 s > max_coast_s
    assert states[2].max_coast_s == 0.5
    reid.select(1)                                                             # a new selection
    assert reid.update(Frame(9, 2.0, img), [a], maps).generation == 2
    j = s0.to_json()
    assert j["measured"] is True and j["generation"] == 1 and len(j["covariance_map"]) == 3


# ---------------------------------------------------------------- the decision's evidence (issue 15)

def levers(**kw):
    base = dict(confirm_frames=1, plausibility=True, calibration=True, handover_s=0.0, link_s=0.0, lost_after_s=0.0,
                handover_frames=1, track_min_frames=1, track_high_share=0.0,
                calib_margin=0.05, gate_margin_m=0.5, max_speed_mps=2.0)
    base.update(kw)
    return ReIDSettings(target=TargetSettings(**base))


def box_track(i, x, det, h=170.0):
    return Track(id=i, box=np.array([x, 100.0, x + 0.4 * h, 100.0 + h]), score=0.9, det_index=det)


def test_an_implausible_candidate_is_not_reidentified_until_the_target_could_be_there():
    """Boxes 170 px tall = 100 px/m: 0.5 m + 2 m/s * t of reach."""
    sm = TargetStateMachine(levers(calibration=False))
    a = box_track(1, 100.0, 0)
    sm.select(1, [a])
    sm.step([a], IMG, False, t=0.0)
    far = box_track(5, 400.0, 0)                        # feet 300 px = 3 m away
    sm.step([far], IMG, True, t=0.2)
    sm.apply_scores(sm.generation, {5: 0.99}, [far], t=0.4)
    assert sm.state == LOST and sm.rejected == {"implausible": 1}   # 0.5 + 0.8 = 1.3 m < 3 m
    sm.apply_scores(sm.generation, {5: 0.99}, [far], t=1.4)         # 0.5 + 2.8 = 3.3 m
    assert sm.state == REIDENTIFIED and sm.target_id == 5


def test_a_candidate_nearer_someone_else_in_appearance_is_not_reidentified():
    rng = np.random.default_rng(1)
    base = rng.normal(0, 1, (3, 64)).astype(np.float32)
    desc = lambda k: base[k] + rng.normal(0, 0.1, 64).astype(np.float32)   # noqa: E731
    # the per-frame calibration (track_calibration false; test_reid_decision.py has the track-level one)
    sm = TargetStateMachine(levers(plausibility=False, track_calibration=False))
    a, b = box_track(1, 100.0, 0), box_track(2, 300.0, 1)
    sm.select(1, [a, b])
    for k in range(10):
        sm.step([a, b], IMG, False, t=0.2 * k, descriptors=np.stack([desc(0), desc(1)]))
    c = box_track(7, 200.0, 0)
    looks_like_b = np.stack([desc(1)])
    sm.step([c], IMG, True, t=2.2, descriptors=looks_like_b)
    sm.apply_scores(sm.generation, {7: 0.99}, [c], looks_like_b, t=2.4)
    assert sm.state == LOST and sm.rejected == {"appearance": 1}
    looks_like_a = np.stack([desc(0)])
    sm.apply_scores(sm.generation, {7: 0.99}, [c], looks_like_a, t=2.6)
    assert sm.state == REIDENTIFIED and sm.target_id == 7
    sm2 = TargetStateMachine(levers(plausibility=False))
    sm2.select(1, [a])
    sm2.step([a], IMG, False, t=0.0, descriptors=np.stack([desc(0)]))
    sm2.step([c], IMG, True, t=0.2)
    sm2.apply_scores(sm2.generation, {7: 0.99}, [c], None, t=0.4)   # no descriptor: unsure
    assert sm2.state == LOST and sm2.rejected == {"no_descriptor": 1}


def test_a_new_track_alone_where_the_target_was_is_handed_over_and_not_when_someone_else_is_there():
    sm = TargetStateMachine(levers(calibration=False, handover_s=1.0))
    a, b = box_track(1, 100.0, 0), box_track(2, 400.0, 1)
    sm.select(1, [a, b])
    sm.step([a, b], IMG, False, t=-0.2)                 # seen twice: a target seen once has no motion
    sm.step([a, b], IMG, False, t=0.0)
    new = box_track(9, 110.0, 0)                        # 10 px from where the target was
    near_b = box_track(2, 140.0, 1)                     # the excluded person walks up
    sm.step([new, near_b], IMG, False, t=0.2)
    assert sm.state == LOST                              # two people within reach: not sure
    sm.step([new, b], IMG, False, t=0.4)
    assert sm.state == REIDENTIFIED and sm.target_id == 9 and sm.handovers == 1 and sm.score is None
    sm2 = TargetStateMachine(levers(calibration=False, handover_s=1.0))
    sm2.select(1, [a])
    sm2.step([a], IMG, False, t=-0.2)
    sm2.step([a], IMG, False, t=0.0)
    unreported = np.array([130.0, 100.0, 198.0, 270.0])  # a detection no track reports yet (tentative)
    sm2.step([new], IMG, False, t=0.2, boxes=np.stack([new.box, unreported]))
    assert sm2.state == LOST and sm2.rejected == {"handover_ambiguous": 1}
    sm3 = TargetStateMachine(levers(calibration=False, handover_s=1.0))
    sm3.select(1, [a])
    sm3.step([a], IMG, False, t=-0.2)
    sm3.step([a], IMG, False, t=0.0)
    sm3.step([new], IMG, False, t=0.2, workers_ok=False)
    assert sm3.state == LOST                             # a worker is down: no re-identification
    sm3.step([new], IMG, False, t=1.4)
    assert sm3.state == LOST                             # too late for a handover: the model decides


def test_a_missed_detection_or_two_keep_the_target_tracking_not_measured():
    from edge_app.runtime.reid_workers import TargetReID

    cfg = facade_cfg(target={**OCBP_ONLY, "lost_after_s": 0.4})
    reid = TargetReID(cfg, embedder=None, start=False)
    img = np.zeros(IMG, np.uint8)
    maps = np.zeros((1, C, GH, GW), np.float32)
    a = track(1)
    reid.update(Frame(0, 0.0, img), [a], maps)
    reid.select(1)
    reid.update(Frame(1, 0.2, img), [a], maps)
    gone = [reid.update(Frame(2 + k, 0.4 + 0.2 * k, img), [], None) for k in range(3)]
    assert [(s.state, s.id, s.measured) for s in gone] == [("tracking", 1, False), ("tracking", 1, False),
                                                           ("lost", None, False)]


def test_the_handover_follows_the_targets_predicted_path_through_a_gap_of_seconds():
    """A target walking at 1 m/s (100 px/m) is lost for 2 s: the new track where its
    constant-velocity prediction says it can be is the target, even with another new
    person elsewhere in view; a new person behind it (within walking reach of where it
    was last seen, but off its path) is not."""
    kw = dict(calibration=False, handover_s=3.0, handover_speed_error_mps=1.0, velocity_window_s=1.0)
    for others, expect in (([box_track(8, 100.0, 1)], 9), ([], None)):
        sm = TargetStateMachine(levers(**kw))
        walk = [box_track(1, 100.0 + 100.0 * t, 0) for t in (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)]
        sm.select(1, walk[:1])
        for k, a in enumerate(walk):
            sm.step([a], IMG, False, t=0.2 * k)
        for t in (1.4, 2.0, 2.6):
            sm.step([], IMG, False, t=t)                 # nobody detected: lost
        assert sm.state == LOST
        behind = box_track(8, 100.0, 0)                  # 1 m behind where it was last seen
        sm.step([behind], IMG, False, t=3.0, boxes=np.stack([behind.box]))
        assert sm.state == LOST                          # within reach (4.5 m) but 3 m off the path (gate 2.5 m)
        if expect is None:
            continue
        ahead = box_track(9, 410.0, 0)                   # 0.1 m from the prediction (x 400 at t 3)
        tracks = [ahead] + others
        sm.step(tracks, IMG, False, t=3.0, boxes=np.stack([t.box for t in tracks]))
        assert sm.state == REIDENTIFIED and sm.target_id == expect and sm.handovers == 1


def test_a_detection_without_depth_in_the_predicted_gate_blocks_a_handover_with_depth():
    """Tracks carry camera-frame positions; an untracked detection has none, so it is
    gated on foot points and still counts as a second person there."""
    sm = TargetStateMachine(levers(calibration=False, handover_s=3.0))
    for k in range(6):
        a = box_track(1, 100.0, 0)
        a.xyz = np.array([0.0, 0.0, 3.0])
        if k == 0:
            sm.select(1, [a])
        sm.step([a], IMG, False, t=0.2 * k)
    new = box_track(9, 110.0, 0)
    new.xyz = np.array([0.1, 0.0, 3.0])
    beside = np.array([130.0, 100.0, 198.0, 270.0])      # 0.2 m (foot points) from the prediction
    sm.step([new], IMG, False, t=1.6, boxes=np.stack([new.box, beside]))
    assert sm.state == LOST and sm.rejected == {"handover_ambiguous": 1}
    sm.step([new], IMG, False, t=1.8, boxes=np.stack([new.box]))
    assert sm.state == REIDENTIFIED and sm.target_id == 9


def _walk_then_lose(sm, x0=100.0, speed_px=100.0, k=6):
    """Target 1 walks right at 1 m/s (100 px/m) for 1 s, person 2 beside it, then 1 is lost."""
    for j in range(k):
        a = box_track(1, x0 + speed_px * 0.2 * j, 0)
        b = box_track(2, x0 + speed_px * 0.2 * j, 1)
        b.box = b.box + np.array([0.0, 150.0, 0.0, 150.0])      # 1.5 m lower in the image
        if j == 0:
            sm.select(1, [a, b])
        sm.step([a, b], IMG, False, t=0.2 * j)
    return b


def test_a_handover_through_a_gap_of_several_seconds_with_a_known_person_clearly_off_the_path():
    """After 3.4 s unseen the target's new track is 0.2 m from its prediction; the person
    who walked beside it (excluded: a known non-target) is inside the grown gate but 1.5 m
    farther: the new track is the target, after two frames in a row; with the excluded
    person as near as the new track, or with another new track there, it is not."""
    kw = dict(calibration=False, handover_s=5.0, handover_frames=2, handover_clearance_m=1.0)
    sm = TargetStateMachine(levers(**kw))
    b = _walk_then_lose(sm)
    for t in (1.4, 2.0, 3.0):
        sm.step([b], IMG, False, t=t)
    assert sm.state == LOST
    # prediction at t = 4.4: x = 100 + 100 * 4.4 = 540; b stays at its last place (x 200, 1.5 m lower)
    new = box_track(9, 540.0 + 20.0, 0)
    b2 = box_track(2, 540.0, 1)
    b2.box = b2.box + np.array([0.0, 150.0, 0.0, 150.0])
    sm.step([new, b2], IMG, False, t=4.4, boxes=np.stack([new.box, b2.box]))
    assert sm.state == LOST                                   # one frame: not yet
    sm.step([new, b2], IMG, False, t=4.6, boxes=np.stack([new.box, b2.box]))
    assert sm.state == REIDENTIFIED and sm.target_id == 9 and sm.handovers == 1
    sm2 = TargetStateMachine(levers(**kw))
    b = _walk_then_lose(sm2)
    close = box_track(2, 540.0 + 60.0, 1)                     # the known person 0.4 m from the new track
    for t in (1.4, 4.4, 4.6, 4.8):
        sm2.step([new, close] if t > 4 else [b], IMG, False, t=t, boxes=np.stack([new.box, close.box]))
    assert sm2.state == LOST and sm2.rejected["handover_ambiguous"] == 3


def test_no_handover_far_off_the_prediction_nor_after_the_target_walked_out_of_the_image():
    kw = dict(calibration=False, handover_s=5.0, handover_frames=1, handover_max_gate_m=2.5)
    sm = TargetStateMachine(levers(**kw))
    known = _walk_then_lose(sm)                               # the known person stays in view
    off = box_track(9, 540.0, 0)
    off.box = off.box + np.array([0.0, 300.0, 0.0, 300.0])    # 3 m off the prediction at 4.4 s (gate 4.4 m ungated)
    sm.step([known], IMG, False, t=1.4)
    sm.step([off, known], IMG, False, t=4.4, boxes=np.stack([off.box]))
    assert sm.state == LOST
    sm.step([box_track(10, 540.0, 0), known], IMG, False, t=4.4)
    assert sm.state == REIDENTIFIED and sm.target_id == 10
    out = TargetStateMachine(levers(**kw))                     # last seen at the image's right border
    a = box_track(1, IMG[1] - 60.0, 0)
    out.select(1, [a])
    out.step([a], IMG, False, t=-0.2)
    out.step([a], IMG, False, t=0.0)
    out.step([], IMG, False, t=1.0)
    newcomer = box_track(9, IMG[1] - 60.0, 0)
    out.step([newcomer], IMG, False, t=2.0, boxes=np.stack([newcomer.box]))
    assert out.state == LOST and out.rejected.get("handover_left_view", 0) >= 1


def test_a_known_person_near_the_new_track_is_tolerated_only_when_the_new_track_looks_like_the_target():
    """The excluded person walks 0.3 m from the target's new track: a handover only when the
    new track's descriptor is nearer the target's gallery than the known person's by
    handover_close_margin; a frame where the gate holds no one does not break the run."""
    rng = np.random.default_rng(3)
    base = rng.normal(0, 1, (2, 64)).astype(np.float32)
    desc = lambda k: base[k] + rng.normal(0, 0.05, 64).astype(np.float32)   # noqa: E731
    for looks, expect in ((0, REIDENTIFIED), (1, LOST)):
        sm = TargetStateMachine(levers(calibration=True, handover_s=5.0, handover_frames=2,
                                       handover_close_margin=0.1, handover_margin=-0.1, plausibility=False))
        for j in range(6):
            a, b = box_track(1, 100.0 + 20.0 * j, 0), box_track(2, 100.0 + 20.0 * j, 1)
            b.box = b.box + np.array([0.0, 30.0, 0.0, 30.0])
            if j == 0:
                sm.select(1, [a, b])
            sm.step([a, b], IMG, False, t=0.2 * j, descriptors=np.stack([desc(0), desc(1)]))
        new, known = box_track(9, 300.0, 0), box_track(2, 300.0, 1)
        known.box = known.box + np.array([0.0, 30.0, 0.0, 30.0])
        d = lambda: np.stack([desc(looks), desc(1)])               # noqa: E731
        sm.step([new, known], IMG, False, t=2.0, descriptors=d(), boxes=np.stack([new.box, known.box]))
        sm.step([], IMG, False, t=2.2, boxes=np.zeros((0, 4)))   # nobody detected: the run goes on
        sm.step([new, known], IMG, False, t=2.4, descriptors=d(), boxes=np.stack([new.box, known.box]))
        assert sm.state == expect


def test_no_handover_while_the_trackers_own_track_of_the_target_may_still_live():
    """A tracker that keeps unmatched tracks 3 s would have matched the target to its own
    track within that time: a new track there before then is someone the tracker did not
    take for the target."""
    kw = dict(calibration=False, handover_s=5.0, handover_frames=1)
    for lifetime, expect in ((3.0, LOST), (0.0, REIDENTIFIED)):
        sm = TargetStateMachine(levers(**kw), track_lifetime_s=lifetime)
        known = _walk_then_lose(sm)
        new = box_track(9, 100.0 + 100.0 * 2.0, 0)              # on the prediction, 1 s after the loss
        sm.step([new, known], IMG, False, t=2.0, boxes=np.stack([new.box]))
        assert sm.state == expect
    assert sm.handovers == 1


def test_no_handover_to_a_new_track_walking_another_way_or_one_that_shared_the_gate():
    kw = dict(calibration=False, handover_s=5.0, handover_frames=1, handover_heading_error_mps=1.0)
    sm = TargetStateMachine(levers(**kw))
    known = _walk_then_lose(sm)                                  # the target walked right at 1 m/s
    back = box_track(9, 300.0, 0)
    back.velocity_px = np.array([-20.0, 0.0])                    # 1 m/s left (20 px per 0.2 s frame)
    sm.step([known], IMG, False, t=1.8)
    sm.step([back, known], IMG, False, t=2.0, boxes=np.stack([back.box]))
    assert sm.state == LOST and sm.rejected.get("handover_heading") == 1
    back.velocity_px = np.array([20.0, 0.0])
    sm.step([back, known], IMG, False, t=2.2, boxes=np.stack([back.box]))
    assert sm.state == REIDENTIFIED
    sm2 = TargetStateMachine(levers(**kw))
    known = _walk_then_lose(sm2)
    a, b = box_track(9, 290.0, 0), box_track(10, 310.0, 2)      # two new tracks on the path
    sm2.step([a, b, known], IMG, False, t=2.0, boxes=np.stack([a.box, b.box]))
    sm2.step([a, known], IMG, False, t=2.2, boxes=np.stack([a.box]))   # one walks off: still not sure
    assert sm2.state == LOST and sm2.rejected["handover_ambiguous"] == 2


# ---------------------------------------------------------------- tracklet link (reid/target_link.py)

def _lose_then_turn(sm, known_x=500.0):
    """Target 1 walks right at 1 m/s (boxes 170 px = 100 px/m) for 1 s from x 100, last seen
    at t = 1 s (feet at x 234); a known person (2, excluded) stands at ``known_x`` 1.5 m
    lower in the image; then 1 is hidden."""
    b = None
    for j in range(6):
        a = box_track(1, 100.0 + 20.0 * j, 0)
        b = box_track(2, known_x, 1)
        b.box = b.box + np.array([0.0, 150.0, 0.0, 150.0])
        if j == 0:
            sm.select(1, [a, b])
        sm.step([a, b], IMG, False, t=0.2 * j)
    return b


def test_the_one_new_track_born_within_reach_after_the_targets_track_ended_is_linked():
    """The target turned back while hidden (its constant-velocity prediction at 6 s is 5 m
    right of where it comes back, 1.8 m left of its last sighting): the gate handover cannot
    take it; the link can, once the tracker (max age 3 s) dropped the target's own track,
    after two frames; not with link_s 0."""
    for link_s, expect in ((5.0, REIDENTIFIED), (0.0, LOST)):
        sm = TargetStateMachine(levers(calibration=False, handover_s=5.0, link_s=link_s, handover_frames=2),
                                track_lifetime_s=3.0)
        known = _lose_then_turn(sm)
        for t in (1.6, 3.0, 5.0):
            sm.step([known], IMG, False, t=t)
        back = box_track(9, 20.0, 0)
        sm.step([back, known], IMG, False, t=6.0, boxes=np.stack([back.box, known.box]))
        assert sm.state == LOST                                    # one frame: not yet
        sm.step([back, known], IMG, False, t=6.2, boxes=np.stack([back.box, known.box]))
        assert sm.state == expect and sm.handovers == 0
    assert sm.links == 0
    sm = TargetStateMachine(levers(calibration=False, link_s=5.0, handover_frames=1), track_lifetime_s=3.0)
    known = _lose_then_turn(sm)
    back = box_track(9, 20.0, 0)
    sm.step([back, known], IMG, False, t=3.8)
    assert sm.state == LOST                                        # the tracker's own track may still live
    sm2 = TargetStateMachine(levers(calibration=False, link_s=5.0, handover_frames=1), track_lifetime_s=3.0)
    known = _lose_then_turn(sm2)
    sm2.step([back, known], IMG, False, t=4.2)
    assert sm2.state == REIDENTIFIED and sm2.target_id == 9 and sm2.links == 1
    sm2.step([back, known], IMG, False, t=4.4)
    assert sm2.state == REIDENTIFIED and sm2.target_id == 9 and sm2.links == 1


def test_no_link_when_someone_else_could_be_the_new_track():
    """Each of these leaves a second person who could be the one born: two new tracks within
    reach (even if one walked off), the known person hidden near the birth, a birth while the
    target's own track lived (the tracker did not take it for the target); and none to a birth
    out of reach, to a newcomer at the image border, nor after the target was last seen there."""
    def run(frames, known_x=500.0, **kw):
        sm = TargetStateMachine(levers(calibration=False, link_s=5.0, handover_frames=1, **kw), track_lifetime_s=3.0)
        known = _lose_then_turn(sm, known_x)
        for t, people in frames:
            sm.step([known if p == "known" else p for p in people], IMG, False, t=t)
        return sm

    a, b = box_track(9, 20.0, 0), box_track(10, 300.0, 1)
    sm = run([(4.2, [a, b]), (4.4, [a])])                           # two births in reach
    assert sm.state == LOST and sm.rejected["link_ambiguous"] == 2
    sm = run([(4.2, [a]), (4.4, [a])], known_x=20.0)                # the known person hidden beside the birth
    assert sm.state == LOST and sm.rejected["link_competitor"] == 2
    assert run([(4.2, [a, "known"])]).state == REIDENTIFIED         # the known person in view: no competitor
    at = box_track(9, 200.0, 0)                                     # born 0.5 s after the loss where the target was
    sm = run([(1.5, [at, "known"]), (4.2, [at, "known"])])
    assert sm.state == LOST and sm.rejected["link_refused"] == 1
    far = box_track(9, 534.0, 0)
    far.box = far.box + np.array([0.0, 190.0, 0.0, 190.0])          # 3.3 m right, 1.9 m lower: 3.8 m away
    assert run([(4.2, [far, "known"])]).state == REIDENTIFIED       # reach 0.5 + 2 m/s * 3.2 s = 6.9 m
    sm = run([(4.2, [far, "known"])], max_speed_mps=0.8)            # reach 3.1 m
    assert sm.state == LOST and not sm.rejected
    edge = box_track(9, 2.0, 0)                                     # a newcomer at the left border
    sm = run([(4.2, [edge, "known"]), (4.4, [edge, "known"])])
    assert sm.state == LOST and not sm.rejected
    out = TargetStateMachine(levers(calibration=False, link_s=5.0, handover_frames=1), track_lifetime_s=3.0)
    a1 = box_track(1, IMG[1] - 60.0, 0)                             # last seen at the right border
    out.select(1, [a1])
    out.step([a1], IMG, False, t=0.0)
    new = box_track(9, IMG[1] - 300.0, 0)
    out.step([new], IMG, False, t=3.4)
    out.step([new], IMG, False, t=3.6)
    assert out.state == LOST and out.links == 0



def test_a_track_the_tracker_refused_for_the_target_does_not_block_a_later_one():
    """A person born beside the target's last place 0.4 s after the loss, while the tracker
    still had the target's track (and did not take the person for it), stays in view; the
    target comes back at 4.4 s as a new track: that one is linked."""
    sm = TargetStateMachine(levers(calibration=False, link_s=5.0, handover_frames=1), track_lifetime_s=3.0)
    known = _lose_then_turn(sm)
    other = box_track(9, 260.0, 0)                                   # 0.6 m from the last sighting
    for t in (1.4, 2.4, 4.2):
        sm.step([other, known], IMG, False, t=t)
    assert sm.state == LOST and sm.rejected["link_refused"] == 1
    back = box_track(10, 20.0, 1)
    sm.step([other, back, known], IMG, False, t=4.4)
    assert sm.state == REIDENTIFIED and sm.target_id == 10 and sm.links == 1

def test_the_gate_is_kept_in_the_map_frame_while_the_robot_drives():
    """The target stands 3 m ahead; while it is hidden the robot drives 2 m towards it. In
    the camera frame the target is then 2 m nearer: the gate (0.5 m + 1 m/s * 1.8 s, at most
    1.5 m) around the map-frame prediction takes the new track where the target stands, and
    not a stranger where the target stood in the camera's view (2 m off in the map)."""
    from edge_app.runtime.reid_workers import TargetReID

    tgt = dict(OCBP_ONLY, handover_s=5.0, handover_frames=1, lost_after_s=0.0, handover_heading_error_mps=10.0)
    img = np.zeros(IMG, np.uint8)

    def pose(x):
        p = np.eye(4)
        p[0, 3] = x
        return p

    for who, z, expect in ((9, 1.0, REIDENTIFIED), (10, 3.0, LOST)):
        reid = TargetReID(facade_cfg(target=tgt), embedder=None, start=False)   # the default tracker: 1.5 s
        a = box_track(1, 200.0, 0)
        a.xyz = np.array([0.0, 0.0, 3.0])
        reid.update(Frame(0, 0.0, img), [a], None, robot_pose=pose(0.0))
        reid.select(1)
        for k in range(1, 6):
            reid.update(Frame(k, 0.2 * k, img), [a], None, robot_pose=pose(0.0))
        for k in range(6, 12):                                   # hidden; the robot drives 2 m
            reid.update(Frame(k, 0.2 * k, img), [], None, robot_pose=pose(2.0 * (k - 5) / 6))
        new = box_track(who, 200.0, 0)
        new.xyz = np.array([0.0, 0.0, z])
        s = reid.update(Frame(14, 2.8, img), [new], None, robot_pose=pose(2.0), boxes=np.stack([new.box]))
        assert s.state == expect and reid.machine.handovers == (expect == REIDENTIFIED)
        reid.close(0.0)



def test_no_gate_handover_when_a_known_person_hidden_near_the_birth_could_be_the_new_track():
    """The person who walked beside the target (1.5 m lower) is hidden too: a new track on
    the target's prediction 1 s later may be either (1.8 m from the known person's last
    place, within its reach 0.5 m + 2 m/s * 1 s); with the known person in view it is the target."""
    kw = dict(calibration=False, handover_s=5.0, handover_frames=1)
    for known_in_view, expect in ((False, LOST), (True, REIDENTIFIED)):
        sm = TargetStateMachine(levers(**kw))
        known = _walk_then_lose(sm)
        new = box_track(9, 300.0, 0)
        sm.step([new, known] if known_in_view else [new], IMG, False, t=2.0, boxes=np.stack([new.box]))
        assert sm.state == expect
    assert TargetStateMachine(levers(**kw)).rejected == {} and sm.handovers == 1


def test_no_motion_reidentification_of_a_target_seen_in_one_frame_only():
    """A target seen once has no velocity (the gate predicts it standing) and may be anyone
    who flashed by: neither the gate handover nor the link takes a new track where it was;
    seen twice (motion_min_sightings 2), both do."""
    for seen, expect in ((1, LOST), (2, REIDENTIFIED)):
        for kw in (dict(handover_s=5.0), dict(link_s=5.0)):
            sm = TargetStateMachine(levers(calibration=False, handover_frames=1, **kw), track_lifetime_s=0.0)
            a = box_track(1, 200.0, 0)
            sm.select(1, [a])
            for k in range(seen):
                sm.step([a], IMG, False, t=0.2 * k)
            new = box_track(9, 205.0, 0)
            sm.step([new], IMG, False, t=1.0, boxes=np.stack([new.box]))
            assert sm.state == expect, (seen, kw)
            if seen == 1 and "handover_s" in kw:
                assert sm.rejected == {"handover_seen_once": 1}


# ------------------------------- overruling the tracker on appearance (a birth while the target's track lived)

def _walk_then_lose_seen(sm, desc, known_dy=150.0):
    """As _walk_then_lose, with descriptors: the target (1) looks like ``desc(0)``, the person
    beside it (2, excluded) like ``desc(1)``; both galleries are filled."""
    b = None
    for j in range(6):
        a = box_track(1, 100.0 + 20.0 * j, 0)
        b = box_track(2, 100.0 + 20.0 * j, 1)
        b.box = b.box + np.array([0.0, known_dy, 0.0, known_dy])
        if j == 0:
            sm.select(1, [a, b])
        sm.step([a, b], IMG, False, t=0.2 * j, descriptors=np.stack([desc(0), desc(1)]))
    return b


def _people(seed=5):
    rng = np.random.default_rng(seed)
    base = rng.normal(0, 1, (2, 64)).astype(np.float32)
    return lambda k: base[k] + rng.normal(0, 0.05, 64).astype(np.float32)   # noqa: E731


def test_a_new_track_on_the_path_while_the_trackers_track_lives_is_handed_over_only_when_it_looks_like_the_target():
    """The tracker (max age 3 s) keeps the target's track but starts a new one on the target 1 s
    after the loss: without descriptors the machine waits for the tracker; with them the new
    track is the target when it is clearly nearer the target's gallery than anyone else's
    (handover_close_margin), and not when it looks like the known person."""
    desc = _people()
    kw = dict(handover_s=5.0, handover_frames=1, plausibility=False, handover_close_margin=0.1)
    for looks, calibration, overrule, expect in ((0, True, True, REIDENTIFIED), (1, True, True, LOST),
                                                 (0, False, True, LOST), (0, True, False, LOST)):
        sm = TargetStateMachine(levers(calibration=calibration, appearance_overrule=overrule, **kw),
                                track_lifetime_s=3.0)
        known = _walk_then_lose_seen(sm, desc)
        new = box_track(9, 300.0, 0)                                 # on the prediction at t = 2 s
        sm.step([new, known], IMG, False, t=2.0, descriptors=np.stack([desc(looks), desc(1)]),
                boxes=np.stack([new.box, known.box]))
        assert sm.state == expect, (looks, calibration)
        assert sm.handovers == (expect == REIDENTIFIED)
        if not calibration:
            assert sm.rejected == {"handover_track_alive": 1}


def test_a_known_person_hidden_near_the_birth_does_not_block_a_new_track_that_clearly_looks_like_the_target():
    """The person who walked beside the target is hidden too (a competitor by motion): the new
    track on the target's path is the target only when its descriptor says so by
    handover_close_margin; when it looks like the hidden person it is not handed over."""
    desc = _people(6)
    kw = dict(calibration=True, handover_s=5.0, handover_frames=1, plausibility=False, handover_close_margin=0.1)
    for looks, overrule, expect in ((0, True, REIDENTIFIED), (1, True, LOST), (0, False, LOST)):
        sm = TargetStateMachine(levers(appearance_overrule=overrule, **kw))
        _walk_then_lose_seen(sm, desc)
        new = box_track(9, 300.0, 0)
        sm.step([new], IMG, False, t=2.0, descriptors=np.stack([desc(looks)]), boxes=np.stack([new.box]))
        assert sm.state == expect
        if expect == LOST:
            assert sm.rejected == {"handover_competitor": 1}


def test_a_birth_while_the_targets_track_lived_is_linked_when_it_clearly_looks_like_the_target():
    """The target turned back while hidden (off its prediction: no gate handover) and the
    tracker started a new track on it 0.6 s after the loss, while it still kept the target's
    own: without descriptors the link refuses it (the tracker's word); with them it links it
    when it is clearly nearer the target's gallery than the known person's."""
    desc = _people(7)
    for looks, calibration, overrule, expect in ((0, True, True, REIDENTIFIED), (1, True, True, LOST),
                                                 (0, False, True, LOST), (0, True, False, LOST)):
        sm = TargetStateMachine(levers(calibration=calibration, appearance_overrule=overrule, handover_s=5.0,
                                       link_s=5.0, handover_frames=1, plausibility=False), track_lifetime_s=3.0)
        known = None
        for j in range(6):
            a = box_track(1, 100.0 + 20.0 * j, 0)
            known = box_track(2, 500.0, 1)
            known.box = known.box + np.array([0.0, 150.0, 0.0, 150.0])
            if j == 0:
                sm.select(1, [a, known])
            sm.step([a, known], IMG, False, t=0.2 * j, descriptors=np.stack([desc(0), desc(1)]))
        back = box_track(9, 60.0, 0)                  # 1.4 m behind its last place, 2 m off its prediction
        for t in (1.6, 1.8):
            sm.step([back, known], IMG, False, t=t, descriptors=np.stack([desc(looks), desc(1)]),
                    boxes=np.stack([back.box, known.box]))
        assert sm.state == expect, (looks, calibration, sm.rejected)
        assert sm.links == (expect == REIDENTIFIED) and sm.handovers == 0


def test_the_default_grace_bridges_the_target_tracks_usual_gaps_without_flicker():
    """At 5 Hz on a 7 fps video the loop takes frames 0, 1, 2, 4, 5, 7, ...: three missed loop
    frames leave the target's own track unseen 0.71 s. With the default grace the state
    stays 'tracking' (not measured) through such a gap and back; after a longer absence it is lost."""
    sm = TargetStateMachine(ReIDSettings(target=TargetSettings(handover_s=0.0, link_s=0.0)))
    a = box_track(1, 100.0, 0)
    sm.select(1, [a])
    states = []
    for f, seen in ((0, 1), (1, 1), (2, 1), (4, 0), (5, 0), (7, 0), (8, 1), (9, 0), (11, 0), (12, 0), (14, 0),
                    (15, 0), (16, 0)):
        sm.step([a] if seen else [], IMG, False, t=f / 7.0)
        states.append(sm.state)
    assert states[:9] == [TRACKING] * 9
    assert states[-1] == LOST and TRACKING in states[9:]


def test_a_new_track_that_clearly_looks_like_the_target_is_handed_it_during_the_grace():
    """The target's detections stop; 0.4 s later (inside the 1 s grace, the tracker still keeps
    the target's track) a new track on its path clearly looks like it: with motion_in_grace it
    is the target at once; without, the state waits out the grace first. One that looks like
    the known person is not handed it either way."""
    desc = _people(8)
    kw = dict(handover_s=5.0, handover_frames=1, plausibility=False, handover_close_margin=0.1, lost_after_s=1.0)
    for looks, in_grace, expect in ((0, True, REIDENTIFIED), (0, False, TRACKING), (1, True, TRACKING)):
        sm = TargetStateMachine(levers(motion_in_grace=in_grace, **kw), track_lifetime_s=3.0)
        known = _walk_then_lose_seen(sm, desc)
        new = box_track(9, 200.0, 0)                                 # on the prediction at t = 1.4 s
        sm.step([new, known], IMG, False, t=1.4, descriptors=np.stack([desc(looks), desc(1)]),
                boxes=np.stack([new.box, known.box]))
        assert sm.state == expect, (looks, in_grace, sm.rejected)
        assert sm.handovers == (expect == REIDENTIFIED) and sm.target_id == (9 if expect == REIDENTIFIED else 1)
