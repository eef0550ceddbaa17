"""The target's own track matched onto someone else after a coast (reid.own_track), and the
tracklet link's appearance margin (reid.target.link_margin)."""
import numpy as np

from edge_app.reid.settings import ReIDSettings, TargetSettings
from edge_app.reid.target import LOST, REIDENTIFIED, TRACKING, TargetStateMachine
from edge_app.types import Track

IMG = (480, 960, 3)


def box_track(i, x, det, h=170.0, y=100.0):
    """A person ``h`` px tall (100 px per m at 1.7 m) with the box's left edge at ``x``."""
    return Track(id=i, box=np.array([x, y, x + 0.4 * h, y + h]), score=0.9, det_index=det)


def machine(**kw):
    return TargetStateMachine(ReIDSettings(target=TargetSettings(**kw)), track_lifetime_s=3.0)


def _stand_while_someone_walks_past(sm, walker_dy=0.0):
    """Target 1 stands at x 400 from t 0 to 1 s and is then hidden (its track coasts); person 2
    (excluded: seen beside the target) walks right at 1 m/s from x 100 and is hidden from
    t 1.8 s (behind the same occluder); returns the frames' tracks at t 1.6 s."""
    for j in range(9):
        t = 0.2 * j
        a = box_track(1, 400.0, 0 if t <= 1.0 else None)
        b = box_track(2, 100.0 + 100.0 * t, 1, y=100.0 + walker_dy)
        if j == 0:
            sm.select(1, [a, b])
        sm.step([a, b], IMG, False, t=t)
    return a, b


def test_the_targets_track_matched_onto_a_hidden_walker_is_a_loss_not_a_stranger_followed():
    """At t 2 s the tracker matches the target's coasting track to a detection where the walker
    is predicted (x 300; the target's own prediction, standing, is 1 m away): the target is lost
    at once (not followed inside the 1 s grace), gives no training sample and no sighting, and
    stays lost while the track keeps following the walker; with own_jump_ratio 0 (the check off)
    the machine follows the walker."""
    for ratio, expect in ((0.5, LOST), (0.0, TRACKING)):
        sm = machine(own_jump_ratio=ratio)
        _stand_while_someone_walks_past(sm)
        last_seen = sm.last_seen_t
        plan = sm.step([box_track(1, 300.0, 0), box_track(2, 280.0, None)], IMG, True, t=2.0)
        assert sm.state == expect, ratio
        if expect == LOST:
            assert plan.sample is None and sm.last_seen_t == last_seen
            assert sm.rejected.get("own_track_jump") == 1 and sm.guard.jumps == 1 and sm.guard.suspect == 1
            assert 1 not in plan.candidates            # the suspect track is no re-identification candidate
            sm.step([box_track(1, 320.0, 0), box_track(2, 300.0, None)], IMG, True, t=2.2)
            assert sm.state == LOST and sm.last_seen_t == last_seen
        else:
            assert plan.sample == (1, True) and sm.last_seen_t == 2.0


def test_a_rematch_where_the_target_stands_is_the_target_even_with_someone_hidden_nearby():
    """The same scene, the coasting track matched where the target stood (x 400) while the
    walker's prediction is 1 m off: an ordinary re-match, still tracking and measured."""
    sm = machine()
    _stand_while_someone_walks_past(sm)
    plan = sm.step([box_track(1, 400.0, 0), box_track(2, 280.0, None)], IMG, True, t=2.0)
    assert sm.state == TRACKING and plan.sample is not None and sm.last_seen_t == 2.0
    assert sm.guard.suspect is None and sm.guard.jumps == 0


def test_a_suspect_track_is_the_target_again_once_it_stands_in_its_gate_with_nobody_hidden_to_explain_it():
    """After the jump the walker's own track is seen again further right and the target's
    track is matched back where the target stood: tracking again, measured; a match back
    outside the target's gate (or later than handover_s) stays a loss."""
    sm = machine()
    _stand_while_someone_walks_past(sm)
    sm.step([box_track(1, 300.0, 0), box_track(2, 280.0, None)], IMG, True, t=2.0)
    assert sm.state == LOST
    sm.step([box_track(1, 700.0, 0), box_track(2, 330.0, 1)], IMG, True, t=2.4)   # 3 m off the gate
    assert sm.state == LOST and sm.guard.suspect == 1
    plan = sm.step([box_track(1, 400.0, 0), box_track(2, 350.0, 1)], IMG, True, t=2.6)
    assert sm.state == TRACKING and plan.sample is not None and sm.guard.suspect is None
    late = machine(handover_s=1.5)
    _stand_while_someone_walks_past(late)
    late.step([box_track(1, 300.0, 0), box_track(2, 280.0, None)], IMG, True, t=2.0)
    late.step([box_track(1, 400.0, 0), box_track(2, 350.0, 1)], IMG, True, t=2.6)
    assert late.state == LOST and late.guard.suspect == 1


def test_the_facade_does_not_report_a_suspect_track_as_measured():
    from edge_app.config import config_from_dict
    from edge_app.runtime.reid_workers import TargetReID
    from edge_app.types import Frame

    cfg = config_from_dict({"reid": {"target": {"min_train_steps": 10 ** 6}}})
    reid = TargetReID(cfg, embedder=None, start=False)
    frame = lambda t: Frame(index=int(t * 5), t=t, bgr=np.zeros(IMG, np.uint8))  # noqa: E731
    states = []
    for j in range(11):
        t = 0.2 * j
        a = box_track(1, 400.0, 0 if t <= 1.0 else None)
        b = box_track(2, 100.0 + 100.0 * t, 1 if t < 1.8 else None)
        if j == 0:
            reid._last_tracks = [a, b]
            reid.select(1)
        states.append(reid.update(frame(t), [a, b]))
    assert states[5].measured and not states[6].measured
    jump = reid.update(frame(2.2), [box_track(1, 320.0, 0), box_track(2, 300.0, None)])
    assert jump.state == LOST and not jump.measured and jump.id is None
    reid.close(0.0)


# ------------------------------------------------------------------------- the link's margin

def _people(seed=3):
    """Two people's descriptors and a third direction (nobody's)."""
    rng = np.random.default_rng(seed)
    return rng.normal(0, 1, (3, 64)).astype(np.float32)


def test_a_birth_within_reach_is_linked_only_when_it_clearly_looks_like_the_target():
    """The target walks right and is hidden; 4.2 s later (the tracker dropped its track) one
    new track is born within walking reach: it is linked when its descriptor is nearer the
    target's gallery than the known person's by link_margin (0.1), not at a margin of a few
    hundredths (unsure: not re-identified)."""
    base = _people()
    outcomes = {}
    for w, name in ((1.0, "clear"), (None, "thin")):
        sm = TargetStateMachine(ReIDSettings(target=TargetSettings(
            handover_s=0.0, link_s=5.0, handover_frames=1, plausibility=False)), track_lifetime_s=3.0)
        for j in range(6):
            a = box_track(1, 100.0 + 20.0 * j, 0)
            known = box_track(2, 500.0, 1, y=250.0)
            if j == 0:
                sm.select(1, [a, known])
            sm.step([a, known], IMG, False, t=0.2 * j, descriptors=base[:2])
        back = box_track(9, 60.0, 0)
        mix = lambda x: (x * base[0] + (1 - x) * base[1] + base[2])[None].astype(np.float32)  # noqa: E731
        if w is None:   # the mix of the two people (plus a part of nobody's) whose margin is 0.05
            ws = np.linspace(0.0, 1.0, 1001)
            m = np.array([sm.evidence.appearance_margin(back, mix(x)) for x in ws])
            w = float(ws[int(np.argmin(np.abs(m - 0.05)))])
        d = np.concatenate([mix(w), base[1:2]])
        margin = sm.evidence.appearance_margin(back, d)
        sm.step([back, known], IMG, False, t=4.2, descriptors=d)
        outcomes[name] = (sm.state, margin, dict(sm.rejected))
    assert outcomes["clear"][0] == REIDENTIFIED
    state, margin, rejected = outcomes["thin"]
    assert 0.0 < margin < 0.1 and state == LOST and rejected.get("link_appearance") == 1


# ------------------------------------------------------------------------- a false alarm's way back

def _false_alarm_then_walk_on(sm, score: float, until: float = 9.0):
    """The first test's scene with the walker 1.2 m nearer the camera (its feet 120 px lower):
    at t 2 s the target's coasting track is matched where the walker is predicted, and the
    person on it walks on along the walker's predicted path (right at 1 m/s), never within
    the target's gate (capped at 1.5 m; 1.56 m off at the jump), while the walker's track stays
    hidden (the tracker keeps reporting it unmatched); the model scores the track ``score`` in
    every frame it is a candidate. Returns the frames' plans."""
    _stand_while_someone_walks_past(sm, walker_dy=120.0)
    plans = []
    for j in range(int(round((until - 2.0) / 0.2)) + 1):
        t = 2.0 + 0.2 * j
        x = 100.0 + 100.0 * t
        tracks = [box_track(1, x, 0, y=220.0), box_track(2, x - 40.0, None, y=220.0)]
        sm.apply_scores(sm.generation, {1: score} if plans and 1 in plans[-1].candidates else {}, tracks, t=t)
        plans.append(sm.step(tracks, IMG, True, t=t))
        if sm.state != LOST:
            break
    return plans


def test_a_false_alarm_is_no_loss_for_good_the_suspect_track_is_a_model_candidate():
    """A false alarm (the person on the target's own track after the jump is the target: the
    model scores it 0.99) whose track never enters the target's gate, with the hidden walker
    explaining it for the tracker's max age: the gate never takes the track back, so before own_suspect_candidate the target
    was lost for good (the track never a candidate). Now it is scored and, after the full
    track-level evidence (track_min_frames 10; it was born before the loss: no clear candidate),
    re-identified: the target's again, measured, no longer suspect, and not flagged again at
    once. Scored 0.1 (a real switch onto a stranger) it never is; with the setting off it is
    never a candidate (the earlier rule)."""
    sm = machine(calibration=False)
    plans = _false_alarm_then_walk_on(sm, 0.99)
    assert sm.guard.jumps == 1 and 1 in plans[1].candidates
    assert sm.state == REIDENTIFIED and sm.target_id == 1 and sm.guard.suspect is None
    assert sm.ledger.counts(1) == (10, 10) and sm.rejected.get("track_evidence", 0) >= 7
    t = 2.0 + 0.2 * len(plans)
    plan = sm.step([box_track(1, 100.0 + 100.0 * t, 0, y=220.0), box_track(2, 0.0, None)], IMG, True, t=t)
    assert sm.state == REIDENTIFIED and plan.sample is not None and sm.last_seen_t == t and sm.guard.jumps == 1
    stranger = machine(calibration=False)
    _false_alarm_then_walk_on(stranger, 0.1)
    assert stranger.state == LOST and stranger.guard.suspect == 1 and stranger.reidentifications == 0
    before = machine(calibration=False, own_suspect_candidate=False)
    plans = _false_alarm_then_walk_on(before, 0.99)
    assert before.state == LOST and before.guard.suspect == 1 and not any(1 in p.candidates for p in plans)
