"""Track-level evidence of a model re-identification (edge_app.reid.decision) in the state
machine: the candidate track's scores since the loss, and where the target left."""
import numpy as np

from edge_app.reid.decision import ScoreLedger
from edge_app.reid.settings import ReIDSettings, TargetSettings
from edge_app.reid.target import LOST, REIDENTIFIED, TargetStateMachine
from edge_app.types import Track

IMG = (480, 640, 3)


def settings(**kw):
    base = dict(confirm_frames=1, plausibility=False, calibration=False, handover_s=0.0, link_s=0.0,
                lost_after_s=0.0, track_min_frames=4, track_high_share=0.75, clear_candidate=False)
    base.update(kw)
    return ReIDSettings(target=TargetSettings(**base))


def person(i, x, det=0):
    return Track(id=i, box=np.array([x, 150.0, x + 60.0, 330.0]), score=0.9, det_index=det)


def lose_target(sm, last_x=300.0):
    a = person(1, last_x)
    sm.select(1, [a])
    for k in range(3):
        sm.step([a], IMG, False, t=0.2 * k)
    return 0.6


def scored(sm, tid, x, scores, t0):
    c = person(tid, x)
    for k, s in enumerate(scores):
        t = t0 + 0.2 * k
        sm.step([c], IMG, True, t=t)
        sm.apply_scores(sm.generation, {tid: s}, [c], t=t)
        if sm.state != LOST:
            return k
    return None


def test_a_track_that_scored_low_before_its_high_run_is_not_the_target():
    sm = TargetStateMachine(settings())
    t0 = lose_target(sm)
    # a stranger the model is unsure about: low, low, then a run of high scores
    assert scored(sm, 7, 320.0, [0.01, 0.02, 0.99, 0.99, 0.99, 0.99], t0) is None
    assert sm.state == LOST and sm.rejected["track_evidence"] >= 4
    assert sm.ledger.counts(7) == (6, 4)                 # 4 / 6 high: below the 0.75 share
    # it keeps scoring high: 6 / 8 reaches the share at its second frame more
    assert scored(sm, 7, 320.0, [0.99] * 6, t0 + 2.0) == 1
    assert sm.state == REIDENTIFIED and sm.target_id == 7


def test_a_track_scored_high_from_its_first_frame_is_the_target_after_track_min_frames():
    sm = TargetStateMachine(settings())
    t0 = lose_target(sm)
    assert scored(sm, 9, 320.0, [0.99] * 6, t0) == 3     # the 4th scored frame
    assert sm.state == REIDENTIFIED and sm.target_id == 9


def test_no_model_reidentification_after_the_target_was_last_seen_at_the_border():
    for after_exit, expect in ((False, None), (True, 3)):
        sm = TargetStateMachine(settings(model_after_exit=after_exit, exit_margin=0.02))
        t0 = lose_target(sm, last_x=2.0)                  # its last box touches the left border
        assert scored(sm, 9, 100.0, [0.99] * 6, t0) == expect
    assert sm.state == REIDENTIFIED
    sm = TargetStateMachine(settings())
    t0 = lose_target(sm, last_x=2.0)
    scored(sm, 9, 100.0, [0.99] * 6, t0)
    assert sm.rejected == {"left_view": 6}


def test_the_ledger_counts_per_track_starts_over_with_a_new_target_and_stays_bounded():
    ts = TargetSettings(track_min_frames=2, track_high_share=0.5)
    led = ScoreLedger(ts, cap=3)
    led.add({1: 0.9, 2: 0.1})
    led.add({1: 0.1, 2: 0.1})
    assert led.counts(1) == (2, 1) and led.consistent(1) and not led.consistent(2)
    for i in range(3, 8):
        led.add({i: 0.9})
    assert led.counts(1) == (0, 0) and len(led._n) == 3      # the least recently scored went first
    sm = TargetStateMachine(settings())
    lose_target(sm)
    c = person(7, 320.0)
    sm.step([c], IMG, True, t=0.8)
    sm.apply_scores(sm.generation, {7: 0.99}, [c], t=0.8)
    assert sm.ledger.counts(7) == (1, 1)
    sm.select(7, [c])
    assert sm.ledger.counts(7) == (0, 0)


def test_the_confirm_streak_runs_while_the_track_evidence_accumulates():
    # confirm_frames 3 and track_min_frames 4: the 4th scored frame decides (both hold there);
    # before, the streak started only once the track had its 4 frames (the 6th decided)
    for during, expect in ((True, 3), (False, 5)):
        sm = TargetStateMachine(settings(confirm_frames=3, confirm_during_evidence=during))
        t0 = lose_target(sm)
        assert scored(sm, 9, 320.0, [0.99] * 8, t0) == expect
        assert sm.state == REIDENTIFIED and sm.target_id == 9
    # a low frame still breaks the streak: 4 scored with 3 high ends on a run of 2, then 3 in a row
    sm = TargetStateMachine(settings(confirm_frames=3, track_high_share=0.7))
    t0 = lose_target(sm)
    assert scored(sm, 9, 320.0, [0.99, 0.99, 0.1, 0.99, 0.99, 0.99], t0) == 5


def _calibrated(sm, rng):
    """The target (gallery around ``base[0]``) seen beside someone else (``base[1]``)."""
    base = rng.normal(0, 1, (2, 64)).astype(np.float32)
    a, b = person(1, 100.0, 0), person(2, 400.0, 1)
    sm.select(1, [a, b])
    for k in range(10):
        d = np.stack([base[0] + rng.normal(0, 0.1, 64), base[1] + rng.normal(0, 0.1, 64)]).astype(np.float32)
        sm.step([a, b], IMG, False, t=0.2 * k, descriptors=d)
    return base, 2.0


def test_the_calibration_of_a_model_reidentification_is_the_tracks_mean_margin():
    # a returner whose descriptor scatters about the target's side: every other frame it looks
    # nearer the other person (margin < 0), on average nearer the target (mean margin > 0)
    def run(track_calibration):
        rng = np.random.default_rng(3)
        sm = TargetStateMachine(settings(confirm_frames=3, calibration=True, calib_margin=0.0,
                                         track_calibration=track_calibration))
        base, t0 = _calibrated(sm, rng)
        c = person(9, 250.0)
        margins = []
        for k in range(12):
            w = 0.8 if k % 2 == 0 else 0.35            # weight of the target's look in the candidate's
            d = (w * base[0] + (1 - w) * base[1]).astype(np.float32)[None]
            t = t0 + 0.2 * k
            sm.step([c], IMG, True, t=t, descriptors=d)
            margins.append(sm.evidence.appearance_margin(c, d))
            sm.apply_scores(sm.generation, {9: 0.99}, [c], d, t=t)
            if sm.state != LOST:
                return k, margins, sm
        return None, margins, sm

    k, margins, sm = run(False)
    assert k is None and sm.rejected.get("appearance", 0) == 6   # never 3 frames in a row above 0
    assert min(margins[1::2]) < 0 < min(margins[0::2]) and np.mean(margins) > 0
    k, _, sm = run(True)
    assert k == 3 and sm.state == REIDENTIFIED and sm.target_id == 9   # track_min_frames 4, mean > 0
    assert sm.ledger.mean_margin(9) > 0


def test_a_track_that_looks_nearer_someone_else_on_average_is_not_reidentified():
    rng = np.random.default_rng(4)
    sm = TargetStateMachine(settings(confirm_frames=3, calibration=True, calib_margin=0.0))
    base, t0 = _calibrated(sm, rng)
    c = person(9, 250.0)
    for k in range(12):
        w = 0.6 if k % 3 == 0 else 0.3                 # now and then the target's side, mostly the other's
        d = (w * base[0] + (1 - w) * base[1]).astype(np.float32)[None]
        sm.step([c], IMG, True, t=t0 + 0.2 * k, descriptors=d)
        sm.apply_scores(sm.generation, {9: 0.99}, [c], d, t=t0 + 0.2 * k)
    assert sm.state == LOST and sm.ledger.mean_margin(9) < 0
    assert sm.rejected["track_appearance"] >= 8


def test_a_new_track_the_model_singles_out_from_its_birth_needs_only_the_confirm_streak():
    fast = dict(confirm_frames=3, track_min_frames=10, clear_candidate=True)
    sm = TargetStateMachine(settings(**fast))
    t0 = lose_target(sm)
    assert scored(sm, 9, 320.0, [0.99] * 12, t0) == 2          # born inside after the loss, alone high
    assert sm.state == REIDENTIFIED and sm.target_id == 9
    # the same without the lever: the full track-level evidence (10 scored frames)
    sm = TargetStateMachine(settings(**(fast | {"clear_candidate": False})))
    assert scored(sm, 9, 320.0, [0.99] * 12, lose_target(sm)) == 9
    # ever low: the full evidence (10 scored, 0.75 high)
    sm = TargetStateMachine(settings(**fast))
    assert scored(sm, 9, 320.0, [0.1] + [0.99] * 11, lose_target(sm)) == 9
    # born at the border (a newcomer walks in there): the full evidence
    sm = TargetStateMachine(settings(**fast))
    assert scored(sm, 9, 5.0, [0.99] * 12, lose_target(sm)) == 9
    # the target was last seen at the border: no model re-identification, singled out or not
    sm = TargetStateMachine(settings(**fast, exit_margin=0.02))
    assert scored(sm, 9, 320.0, [0.99] * 12, lose_target(sm, last_x=2.0)) is None
    assert sm.rejected == {"left_view": 12}


def test_a_new_track_is_not_singled_out_when_another_candidate_scored_high_beside_it():
    sm = TargetStateMachine(settings(confirm_frames=3, track_min_frames=10, clear_candidate=True))
    t0 = lose_target(sm)
    c, d = person(9, 320.0, 0), person(8, 450.0, 1)
    for k in range(12):
        t = t0 + 0.2 * k
        sm.step([c, d], IMG, True, t=t)
        sm.apply_scores(sm.generation, {9: 0.99, 8: 0.95 if k == 1 else 0.05}, [c, d], t=t)
        if sm.state != LOST:
            break
    assert k == 9 and sm.target_id == 9 and not sm.ledger.unanimous(9) and sm.rejected["track_evidence"] >= 7


def close(i, x, det=0):
    """A person at 1 m from a camera at person height: the box runs from the image's top to its bottom."""
    return Track(id=i, box=np.array([x, 0.0, x + 200.0, 480.0]), score=0.9, det_index=det)


def test_a_close_target_cut_by_the_top_and_bottom_did_not_walk_out_but_one_at_a_side_may_have():
    """The exit rule counts the top and bottom only for a box no taller than exit_tall_fraction
    of the image: a close target lost in the middle of the image (hidden) is re-identified when
    it comes back; lost at the left side it may have walked out (no model re-identification);
    with every edge counting (1.0, the earlier rule) the mid-image loss was a walk-out too."""
    outcomes = {}
    for last_x, tall in ((220.0, 0.5), (2.0, 0.5), (220.0, 1.0)):
        sm = TargetStateMachine(settings(exit_tall_fraction=tall))
        a = close(1, last_x)
        sm.select(1, [a])
        for k in range(3):
            sm.step([a], IMG, False, t=0.2 * k)
        c = close(9, 240.0)
        for k in range(6):
            t = 0.6 + 0.2 * k
            sm.step([c], IMG, True, t=t)
            sm.apply_scores(sm.generation, {9: 0.99}, [c], t=t)
        outcomes[(last_x, tall)] = (sm.state, dict(sm.rejected))
    assert outcomes[(220.0, 0.5)][0] == REIDENTIFIED
    assert outcomes[(2.0, 0.5)] == (LOST, {"left_view": 6})
    assert outcomes[(220.0, 1.0)] == (LOST, {"left_view": 6})
    # a small box at the bottom (an elevated camera: a person walking out there) still counts
    sm = TargetStateMachine(settings())
    low = Track(id=1, box=np.array([300.0, 300.0, 360.0, 479.0]), score=0.9, det_index=0)
    sm.select(1, [low])
    sm.step([low], IMG, False, t=0.0)
    assert sm.evidence.left_view(IMG, sm.settings.target.exit_margin)


def test_a_stranger_born_away_from_where_the_target_vanished_is_no_clear_candidate():
    """The target is lost at x 300 (hidden mid-image); 1.2 s later a stranger steps out from
    behind an occluder 2.4 m away (within walking reach: plausible), alone, scored high for 3
    frames and then not: with the clear_candidate short cut alone it was re-identified on its
    3rd frame (a wrong re-identification); with clear_gate it must earn the full evidence and
    is not re-identified. A track born where the target vanished keeps the short cut, and the
    stranger scored high throughout earns the full evidence (10 frames)."""
    fast = dict(confirm_frames=3, track_min_frames=10, clear_candidate=True, plausibility=True)
    stranger = [0.99, 0.99, 0.99] + [0.3] * 9
    for gate, expect in ((False, 2), (True, None)):
        sm = TargetStateMachine(settings(**fast, clear_gate=gate))
        t0 = lose_target(sm) + 1.0
        assert scored(sm, 9, 560.0, stranger, t0) == expect
        assert sm.state == (LOST if expect is None else REIDENTIFIED)
    sm = TargetStateMachine(settings(**fast))
    assert scored(sm, 9, 560.0, [0.99] * 12, lose_target(sm) + 1.0) == 9
    sm = TargetStateMachine(settings(**fast))
    assert scored(sm, 9, 330.0, [0.99] * 12, lose_target(sm) + 1.0) == 2
