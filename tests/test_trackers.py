"""One suite over all four person trackers (constructed scenes, deterministic)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from edge_app.config import config_from_dict
from edge_app.tracking import (TRACKERS, InvalidDetectionsError, Tracker, make_tracker,
                               sanitize_detections)
from edge_app.tracking.settings import TrackingSettings
from edge_app.tracking.frame_clock import frames_lasting
from edge_app.types import Detections, Frame

NAMES = ["sort", "bytetrack", "depth_sort", "appearance"]
DIM = 16


def box(cx, cy, w=60.0, h=180.0):
    return [cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]


def dets(frame, boxes, scores=None, emb=None, xyz=None, kpts=None) -> Detections:
    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    s = np.full(len(b), 0.9, np.float32) if scores is None else np.asarray(scores, np.float32)
    return Detections(b, s, kpts, None if xyz is None else np.asarray(xyz, float),
                      None if emb is None else np.asarray(emb, np.float32), frame)


def unit(rng, n=1):
    v = rng.normal(size=(n, DIM))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def settings_for(name, **section_overrides) -> TrackingSettings:
    s = TrackingSettings(tracker=name)
    if section_overrides:
        s = dataclasses.replace(s, **{name: dataclasses.replace(getattr(s, name), **section_overrides)})
    return s


def ids_of(tracks) -> dict:
    """detection row -> reported track id."""
    return {t.det_index: t.id for t in tracks}


@pytest.fixture(params=NAMES)
def name(request):
    return request.param


def test_factory_builds_the_configured_tracker(name):
    tr = make_tracker(config_from_dict({"tracking": {"tracker": name}}).tracking)
    assert isinstance(tr, TRACKERS[name][0]) and isinstance(tr, Tracker) and tr.name == name


def test_empty_frames_then_a_person(name):
    tr = make_tracker(settings_for(name))
    for f in range(5):
        assert tr.update(Detections.empty(f)) == []
    reported = []
    for f in range(5, 12):
        out = tr.update(dets(f, [box(100 + 5 * f, 200)]))
        reported += [t.id for t in out]
        assert all(t.det_index == 0 and t.time_since_update == 0 for t in out)
    assert reported and set(reported) == {1}
    for f in range(12, 15):
        assert tr.update(Detections.empty(f)) == []


def test_new_tracker_and_reset_start_at_id_1(name):
    def first_ids(tr):
        ids = set()
        for f in range(6):
            ids |= {t.id for t in tr.update(dets(f, [box(100 + 4 * f, 200), box(400 - 4 * f, 260)]))}
        return ids

    a = make_tracker(settings_for(name))
    assert first_ids(a) == {1, 2}
    b = make_tracker(settings_for(name))  # no shared counter between instances
    assert first_ids(b) == {1, 2}
    a.reset()
    assert first_ids(a) == {1, 2}


def gap_settings(name):
    # SORT's paper value max_age=1 cannot bridge a 3-frame gap: give SORT 5 frames
    # (depth_sort's default max_age_s = 1 s is 5 frames at its 0.2 s frame period).
    if name == "sort":
        return settings_for(name, max_age=5)
    return settings_for(name)


def frames_of_seconds(section, seconds: float) -> int:
    return int(round(seconds / section.frame_period_s))


def test_person_missing_fewer_than_max_age_frames_keeps_id(name):
    tr = make_tracker(gap_settings(name))
    seen = []
    for f in range(30):
        missing = 10 <= f < 13  # 3 frames without a detection
        out = tr.update(Detections.empty(f) if missing else dets(f, [box(100 + 6 * f, 240)]))
        seen.append([t.id for t in out])
        if missing:
            assert out == []
    before, after = seen[9], seen[-1]
    assert before == after == [1]
    assert {i for ids in seen for i in ids} == {1}


def test_person_missing_longer_than_max_age_gets_a_new_id(name):
    s = gap_settings(name)
    limit = {"sort": s.sort.max_age, "depth_sort": frames_of_seconds(s.depth_sort, s.depth_sort.max_age_s),
             "bytetrack": frames_of_seconds(s.bytetrack, s.bytetrack.max_lost_s),
             "appearance": frames_lasting(s.appearance.max_age_s, s.appearance.frame_period_s)}[name]
    tr = make_tracker(s)
    ids = set()
    for f in range(10):
        ids |= {t.id for t in tr.update(dets(f, [box(300, 240)]))}
    for f in range(10, 10 + limit + 1):
        tr.update(Detections.empty(f))
    for f in range(10 + limit + 1, 10 + limit + 10):
        ids |= {t.id for t in tr.update(dets(f, [box(300, 240)]))}
    assert ids == {1, 2}


def test_two_people_crossing_keep_ids(name):
    """Straight crossing: motion alone must be enough for every tracker."""
    tr = make_tracker(settings_for(name))
    per_frame = []
    for f in range(40):
        a, b = box(100 + 8 * f, 240), box(420 - 8 * f, 240)
        out = tr.update(dets(f, [a, b]))
        per_frame.append(ids_of(out))
    start, end = per_frame[5], per_frame[-1]
    assert len(start) == 2 and start == end


def bounce(n=24, speed=6.0):
    """Two people meet (identical boxes at frame n/2) and turn back: a constant-velocity
    model predicts they crossed, so motion alone swaps them."""
    half = n // 2
    for f in range(n):
        k = f if f <= half else 2 * half - f
        yield f, box(240 + speed * k, 300), box(240 + speed * (2 * half - k), 300)


@pytest.mark.parametrize("cue", ["depth", "appearance"])
def test_meet_and_turn_back_needs_the_right_cue(name, cue):
    """depth_sort keeps ids given depth, appearance given descriptors; the others swap."""
    rng = np.random.default_rng(3)
    emb = unit(rng, 2) if cue == "appearance" else None
    xyz = np.array([[0.3, 0.0, 2.0], [0.3, 0.0, 5.0]]) if cue == "depth" else None
    tr = make_tracker(settings_for(name))
    per_frame = [ids_of(tr.update(dets(f, [a, b], emb=emb, xyz=xyz))) for f, a, b in bounce()]
    start, end = per_frame[5], per_frame[-1]
    assert len(start) == 2 and len(end) == 2
    must_win = (name, cue) in {("depth_sort", "depth"), ("appearance", "appearance")}
    if must_win:
        assert end == start
    else:
        assert end == {0: start[1], 1: start[0]}  # swapped


def test_depth_sort_without_depth_is_plain_sort():
    rng = np.random.default_rng(5)
    sort = make_tracker(settings_for("sort"))
    # SORT's min_hits = 3 frames; depth_sort counts seconds (0.6 s = 3 frames at its 5 Hz default)
    dsort = make_tracker(settings_for("depth_sort", min_hits_s=0.6))
    for f in range(40):
        n = int(rng.integers(0, 4))
        b = [box(*c) for c in rng.uniform([100, 200], [500, 300], size=(n, 2))] + [box(100 + 5 * f, 240)]
        xyz = np.full((len(b), 3), np.nan)
        xyz[0, 2] = 0.0  # a zero depth that slipped through is ignored too (NaN x)
        a, d = sort.update(dets(f, b)), dsort.update(dets(f, b, xyz=xyz))
        assert [(t.id, t.det_index) for t in a] == [(t.id, t.det_index) for t in d]
        for ta, td in zip(a, d):
            np.testing.assert_allclose(ta.box, td.box, rtol=1e-6)
            assert np.isnan(td.velocity_mps).all()  # no made-up camera-frame velocity


def test_depth_sort_prefers_the_detection_whose_position_agrees_to_one_without_depth():
    """The defect of the benchmark scene eth following (frame 18): a walker's track met its own
    detection (IoU 0.50, position agreeing, d^2 0.3) and a fragment without depth (IoU 0.31);
    charged -IoU alone, the fragment was cheaper and took the track, and the walker's own
    detection started a new track, hidden for min_hits frames."""
    tr = make_tracker(settings_for("depth_sort"))
    for f in range(6):
        out = tr.update(dets(f, [box(300 + 10 * f, 240)], xyz=[[0.5 + 0.05 * f, 0.0, 4.0]]))
    assert [t.id for t in out] == [1]
    f = 6
    own = box(300 + 10 * f + 25, 240)     # IoU ~0.4 with the prediction, position where expected
    fragment = box(300 + 10 * f, 200, h=110)  # inside the predicted box, IoU ~0.57, no depth
    out = tr.update(dets(f, [fragment, own], xyz=[[np.nan] * 3, [0.5 + 0.05 * f, 0.0, 4.0]]))
    assert {t.id: t.det_index for t in out}.get(1) == 1


def test_depth_sort_pair_outside_the_gate_cannot_push_a_good_pair_out():
    """The defect of the benchmark scene hotel following (frame 41): the target's track met
    its detection (d^2 0); a person stepping in 0.8 m away and a walker's track 4 m away were
    both far outside the gate. Solving over all pairs first (SORT's rule) took target track +
    newcomer (d^2 15) and walker track + target detection (d^2 86) as cheaper than the walker
    track + newcomer (d^2 136), then dropped both pairs: the target lost its track."""
    tr = make_tracker(settings_for("depth_sort"))
    fx = 376.7

    def u(x, z):
        return 320 + fx * x / z
    for f in range(8):
        xb, zb = -1.5 + 0.05 * f, 4.0 + 0.03 * f
        b = [box(u(0, 1.44), 240, 200, 480), box(u(xb, zb), 240, 60, 180)]
        out = tr.update(dets(f, b, xyz=[[0, 0, 1.44], [xb, 0, zb]]), Frame(index=f, t=0.2 * f, bgr=None))
    assert [t.id for t in out] == [1, 2]
    b = [box(u(0, 1.44), 240, 200, 480), box(u(-0.56, 0.82), 240, 300, 480)]
    out = tr.update(dets(8, b, xyz=[[0, 0, 1.44], [-0.56, 0, 0.82]]), Frame(index=8, t=1.6, bgr=None))
    assert {t.id: t.det_index for t in out} == {1: 0}


def test_depth_sort_mixed_depth_never_crashes_and_copies_xyz():
    tr = make_tracker(settings_for("depth_sort"))
    for f in range(20):
        xyz = np.array([[0.1, 0.0, 3.0 + 0.05 * f], [np.nan, np.nan, np.nan]])
        if f % 3 == 0:
            xyz[0] = np.nan  # depth drops out now and then
        out = tr.update(dets(f, [box(100 + 5 * f, 240), box(400, 240)], xyz=xyz))
        for t in out:
            np.testing.assert_array_equal(t.xyz, xyz[t.det_index])
    by_row = ids_of(out)
    assert len(by_row) == 2
    v = [t.velocity_mps for t in out if t.det_index == 0][0]
    # z grows 0.05 m/frame at 5 Hz = 0.25 m/s
    assert v[2] == pytest.approx(0.25, abs=0.08) and np.isnan(v[1])


def _occluded_walker(tr, frame_t=None, gap=range(10, 13), n=20):
    """One person with depth, missing in ``gap`` frames; per frame the reported ids."""
    seen = []
    for f in range(n):
        fr = None if frame_t is None else Frame(index=f, t=f * frame_t, bgr=np.zeros((4, 4, 3), np.uint8))
        d = Detections.empty(f) if f in gap else dets(f, [box(200 + 4 * f, 240)], xyz=[[0.2, 0.0, 3.0]])
        seen.append([t.id for t in tr.update(d, fr)])
    return seen


@pytest.mark.parametrize("keep", [True, False])
def test_depth_sort_reports_a_confirmed_track_at_once_after_coasting(keep):
    # min_hits_s 0.6 s = 3 frames at 5 Hz (SORT's count), so that SORT's rule shows
    seen = _occluded_walker(make_tracker(settings_for("depth_sort", keep_confirmed=keep, min_hits_s=0.6)))
    assert seen[9] == [1] and seen[10:13] == [[], [], []]
    if keep:  # DeepSORT's states: still confirmed, reported when matched again
        assert seen[13:] == [[1]] * 7
    else:     # SORT's rule: hidden until 3 new consecutive hits (the re-match is the first)
        assert seen[13:15] == [[], []] and seen[15:] == [[1]] * 5


@pytest.mark.parametrize("hz, first_reported", [(5.0, 11), (25.0, 13), (30.0, 14)])
def test_depth_sort_confirms_a_new_track_in_seconds(hz, first_reported):
    """min_hits_s 0.12 s: SORT's 3 hits after the first detection at 25 fps (4 at 30 fps), 1 at
    5 Hz: a person stepping into view at frame 10 is reported from its second detection."""
    tr = make_tracker(settings_for("depth_sort", min_hits_s=0.12))
    reported = []
    for f in range(20):
        b = [box(100, 240)] + ([box(400 + 2 * f, 240)] if f >= 10 else [])
        xyz = [[-1.0, 0.0, 3.0]] + ([[1.0, 0.0, 3.0]] if f >= 10 else [])
        out = tr.update(dets(f, b, xyz=xyz), Frame(index=f, t=f / hz, bgr=None))
        if any(t.det_index == 1 for t in out):
            reported.append(f)
    assert reported == list(range(first_reported, 20))


def test_frames_lasting_counts_whole_frames_up():
    assert [frames_lasting(0.12, p) for p in (0.2, 0.1, 0.04, 1 / 30)] == [1, 2, 3, 4]
    assert frames_lasting(0.0, 0.2) == 0 and frames_lasting(0.4, 0.2) == 2


@pytest.mark.parametrize("name_, key", [("depth_sort", "max_age_s"), ("bytetrack", "max_lost_s")])
def test_track_life_is_seconds_of_the_frames_clock(name_, key):
    s = settings_for(name_, **{key: 1.0})
    # At 10 Hz one second is 10 frames: a 6-frame gap is bridged ...
    seen = _occluded_walker(make_tracker(s), frame_t=0.1, gap=range(10, 16), n=24)
    assert {i for ids in seen for i in ids} == {1}
    # ... but at 5 Hz (the same frames 0.2 s apart) it is more than 5 frames: a new track.
    seen = _occluded_walker(make_tracker(s), frame_t=0.2, gap=range(10, 16), n=24)
    assert {i for ids in seen for i in ids} == {1, 2}


def test_depth_sort_predicts_across_a_dropped_frame():
    """A walker crossing at 1.5 m/s, 3 m away, seen at 5 Hz; frame 8 is dropped (the next one
    comes 0.4 s later). The track must predict the 0.6 m it walked and report 1.5 m/s."""
    tr = make_tracker(settings_for("depth_sort"))
    fx, z, speed = 400.0, 3.0, 1.5
    for f in [k for k in range(14) if k != 8]:
        x = -1.0 + speed * 0.2 * f
        u = 320 + fx * x / z
        out = tr.update(dets(f, [box(u, 240, w=60, h=170)], xyz=[[x, 0.0, z]]),
                        Frame(index=f, t=0.2 * f, bgr=None))
        assert [t.id for t in out] == [1], f
        if f >= 5:
            assert out[0].velocity_mps[0] == pytest.approx(speed, rel=0.1), f


@pytest.mark.parametrize("name_", ["sort", "depth_sort"])
def test_coasting_track_is_not_taken_by_a_person_at_another_depth(name_):
    """The target (3 m) is hidden for 3 frames by a nearer person (1.6 m) seen only then,
    whose box covers the target's: IoU alone hands the target's coasting track to the
    occluder; depth_sort's (x, z) gate does not."""
    tr = make_tracker(settings_for("sort", max_age=5) if name_ == "sort" else settings_for("depth_sort"))
    target, occluder = [], []
    for f in range(20):
        hidden = 10 <= f < 13
        b, xyz = (box(322, 250, 90, 300), [[0.01, 0.0, 1.6]]) if hidden else (box(320, 240), [[0.0, 0.0, 3.0]])
        out = ids_of(tr.update(dets(f, [b], xyz=xyz)))
        (occluder if hidden else target).append(out.get(0))
    assert target[:10] == [1] * 10
    if name_ == "sort":
        assert 1 in occluder
    else:
        assert 1 not in occluder and set(target) == {1}


def _fast_crosser(tr, frame_t=0.2, n=12):
    """A person 1 m from the camera walks across at 1.5 m/s while another stands 3 m away.
    At 5 Hz the walker moves 0.3 m = 150 px a frame, more than its 100 px box: consecutive
    boxes do not overlap. Returns the walker's reported id per frame."""
    ids = []
    for f in range(n):
        x = -1.2 + 0.3 * f * frame_t / 0.2
        walker = box(320 + 500 * x, 240, 100, 340)
        out = ids_of(tr.update(dets(f, [walker, box(200, 240, 40, 120)], xyz=[[x, 0.0, 1.0], [-0.7, 0.0, 3.0]]),
                               Frame(index=f, t=f * frame_t, bgr=None)))
        ids.append(out.get(0))
    return ids


def test_depth_sort_follows_a_near_walker_whose_boxes_do_not_overlap():
    """Where both have a position the (x, z) gate decides, not the IoU threshold: SORT
    starts a new track every frame, depth_sort keeps one id."""
    walker = _fast_crosser(make_tracker(settings_for("depth_sort")))
    assert walker[:3] == [1, 1, 1] and set(walker) == {1}
    sort_ids = _fast_crosser(make_tracker(settings_for("sort")))
    assert len({i for i in sort_ids if i is not None}) >= 3


def test_depth_sort_motion_noise_is_per_second_not_per_frame():
    """The same walk sampled at 10 Hz: positions move half as far per frame; with the noise
    derived from the frame period the gate still holds the walker (one id)."""
    walker = _fast_crosser(make_tracker(settings_for("depth_sort")), frame_t=0.1, n=24)
    assert set(walker) == {1}
    tr = make_tracker(settings_for("depth_sort"))
    q5, q10 = tr._process_noise(0.2), tr._process_noise(0.1)
    # velocity (m/frame) noise scales with dt^2: a 1 m/s^2 push over 0.2 s is 0.04 m/frame
    assert np.isclose(np.sqrt(q5[9, 9]), 0.04) and np.isclose(np.sqrt(q10[9, 9]), 0.01)


def test_appearance_embedding_is_best_gallery_match_and_gallery_is_bounded():
    rng = np.random.default_rng(1)
    s = settings_for("appearance", gallery_budget=5)
    tr = make_tracker(s)
    base = unit(rng)[0]
    history = []
    for f in range(12):
        e = base + 0.1 * rng.normal(size=DIM)
        e /= np.linalg.norm(e)
        out = tr.update(dets(f, [box(200 + 3 * f, 240)], emb=e[None]))
        if out:
            t = out[0]
            stored = np.array(history[-5:])
            best = stored[np.argmax(stored @ e)]
            np.testing.assert_allclose(t.embedding, best, rtol=1e-6)
        history.append(e.astype(np.float32))
    g = tr.gallery(1)
    assert g.shape == (5, DIM)
    np.testing.assert_allclose(g, np.array(history[-5:]), rtol=1e-6)
    with pytest.raises(KeyError):
        tr.gallery(99)


def test_reported_track_fields(name):
    tr = make_tracker(settings_for(name))
    kp = np.random.default_rng(0).uniform(0, 100, size=(1, 17, 3)).astype(np.float32)
    for f in range(8):
        b = box(100 + 5 * f, 240)
        out = tr.update(dets(f, [box(500, 100), b], scores=[0.8, 0.95], kpts=np.concatenate([kp, kp + 1]),
                             xyz=[[np.nan] * 3, [0.0, 0.0, 2.0]]))
    t = [t for t in out if t.det_index == 1][0]
    np.testing.assert_allclose(t.box, b, atol=2.0)
    np.testing.assert_array_equal(t.keypoints, kp[0] + 1)
    assert t.score == pytest.approx(0.95) and t.confirmed and t.time_since_update == 0
    assert t.hits == 8 and t.age == 8
    assert t.velocity_px == pytest.approx([5.0, 0.0], abs=0.6)   # px per frame, every tracker


# --------------------------------------------------------------------------- bad input

@pytest.mark.parametrize("bad", [[np.nan, 0, 10, 10], [0, 0, np.inf, 10], [5, 5, 5, 20], [0, 9, 10, 3]],
                         ids=["nan", "inf", "zero-width", "negative-height"])
def test_bad_boxes_raise_naming_the_frame(name, bad):
    tr = make_tracker(settings_for(name))
    tr.update(dets(6, [box(100, 200)]))
    with pytest.raises(InvalidDetectionsError, match="frame 7"):
        tr.update(dets(7, [box(100, 200), bad]))
    kept, dropped = sanitize_detections(dets(7, [box(100, 200), bad]))
    assert dropped == 1 and len(kept) == 1
    assert [t.det_index for t in tr.update(kept)] in ([], [0])


def test_nan_score_is_rejected(name):
    with pytest.raises(InvalidDetectionsError, match="frame 3"):
        make_tracker(settings_for(name)).update(dets(3, [box(100, 200)], scores=[np.nan]))


# --------------------------------------------------------------------------- every key used

def rich_scene(seed=0, n_frames=60):
    """Six people with noisy (sometimes jumping) boxes, varied scores, misses, drifting
    descriptors, noisy depth, and one very thin box."""
    rng = np.random.default_rng(seed)
    n = 6
    start = rng.uniform([50, 150, 2.0], [550, 330, 6.0], size=(n, 3))
    vel = rng.uniform([-6, -1, -0.04], [6, 1, 0.04], size=(n, 3))
    looks = unit(rng, n)
    frames = []
    for f in range(n_frames):
        pos = start + f * vel
        keep = rng.random(n) > 0.15
        jump = (rng.random(n) < 0.1) * rng.uniform(30, 90, n)  # detector glitches
        b = [box(p[0] + rng.normal(0, 3) + jump[i], p[1] + rng.normal(0, 3), 60 + rng.normal(0, 3),
                 160 + 10 * i) for i, p in enumerate(pos)]
        b.append([300, 300, 302, 400])  # a 2-px-wide box: valid unless min_box_px is raised
        sc = np.r_[rng.uniform(0.05, 1.0, n), 0.9]
        e = np.r_[looks + 0.25 * rng.normal(size=looks.shape), unit(rng)]
        e /= np.linalg.norm(e, axis=1, keepdims=True)
        xyz = np.c_[pos[:, 2:3] * 0.1, np.zeros(n), pos[:, 2] + rng.normal(0, 0.1, n)]
        xyz = np.r_[xyz, [[np.nan] * 3]]
        idx = np.r_[np.flatnonzero(keep), n]
        frames.append(dets(f, np.array(b)[idx], sc[idx], e[idx], xyz[idx]))
    return frames


def signature(s: TrackingSettings):
    tr = make_tracker(s)
    out = []
    try:
        for d in rich_scene():
            out.append([(t.id, t.det_index, tuple(np.round(t.box, 2)), tuple(np.round(t.velocity_px, 3)),
                        None if t.velocity_mps is None else tuple(np.round(t.velocity_mps, 3)))
                        for t in tr.update(d)])
    except InvalidDetectionsError as e:
        out.append(str(e))
    return out


# A value that must change behaviour on the rich scene, per key (defaults are the papers').
PERTURB = {
    "sort": {"max_age": 4, "min_hits": 1, "iou_threshold": 0.9},
    "depth_sort": {"max_age_s": 0.4, "min_hits_s": 0.6, "keep_confirmed": False, "iou_threshold": 0.9,
                   "gate_probability": 0.6,
                   "position_std_m": 0.02, "position_init_std_m": 3.0, "velocity_init_std_mps": 0.05,
                   "process_accel_mps2": 12.5, "frame_period_s": 0.04},
    "bytetrack": {"high_threshold": 0.8, "low_threshold": 0.4, "new_track_threshold": 0.9,
                  "first_iou_threshold": 0.6, "second_iou_threshold": 0.95, "unconfirmed_iou_threshold": 0.7,
                  "fuse_score": False, "max_lost_s": 0.4, "std_weight_position": 0.2,
                  "threshold_scale": "quantile", "high_quantile": 0.5, "new_track_quantile": 0.8,
                  "quantile_min_count": 400, "report_coasting_s": 0.4, "iou_kind": "height_modulated",
                  "nsa_measurement_noise": True, "reupdate_after_miss": True, "direction_weight": 1.0,
                  "direction_delta_s": 0.6,
                  "std_weight_velocity": 0.1, "frame_period_s": 0.04},
    "appearance": {"max_age_s": 0.4, "frame_period_s": 1.0, "n_init": 1, "max_cosine_distance": 0.05, "gate_probability": 0.9999,
                   "max_iou_distance": 0.3, "gallery_budget": 1, "std_weight_position": 0.2,
                   "std_weight_velocity": 0.1, "birth_quantile": 0.5, "birth_min_count": 300,
                   "report_coasting_s": 0.6, "colour_weight": 0.5},
}


# Keys that act only in a mode: perturbed (and compared) with that mode on.
MODE_OF = {"bytetrack": {k: {"threshold_scale": "quantile"}
                         for k in ("high_quantile", "new_track_quantile", "quantile_min_count")}
           | {"direction_weight": {"first_iou_threshold": 0.0},   # the rich scene's pairs are unambiguous
              "direction_delta_s": {"first_iou_threshold": 0.0, "direction_weight": 1.0}},
           "appearance": {"birth_min_count": {"birth_quantile": 0.5}}}


def test_every_config_key_changes_behaviour(name):
    section = getattr(TrackingSettings(), name)
    keys = {f.name for f in dataclasses.fields(section)}
    assert keys == set(PERTURB[name]), "a key without a behaviour test (or a stale one)"
    base = signature(settings_for(name))
    assert sum(len(x) for x in base) > 50
    unchanged = []
    for k, v in PERTURB[name].items():
        mode = MODE_OF.get(name, {}).get(k, {})
        ref = signature(settings_for(name, **mode)) if mode else base
        if signature(settings_for(name, **mode, **{k: v})) == ref:
            unchanged.append(k)
    assert unchanged == []
    thin = dataclasses.replace(settings_for(name), min_box_px=5.0)
    assert signature(thin) != base and "frame 0" in signature(thin)[-1]


def test_depth_sort_keeps_a_person_a_crosser_partly_hides():
    """The defect of the benchmark scene eth-still (frames 58-59): a crosser 0.6 m nearer cuts
    the target's detection for one frame and 3 of its 4 torso keypoints land on the crosser.
    Positions measured without the occlusion gave the target the crosser's depth, the track
    followed it and the depth gate turned the target's full detection away the next frame.
    With occlusion-aware positions (``person_xyz`` over all the frame's boxes) it stays track 1."""
    from edge_app.tracking.positions import TORSO, person_xyz
    from edge_app.types import Intrinsics

    K = Intrinsics(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480)

    def kp(*pts):
        k = np.zeros((17, 3), np.float32)
        for j, (x, y) in zip(TORSO, pts):
            k[j] = (x, y, 0.9)
        return k

    tr = make_tracker(settings_for("depth_sort"))
    target_ids = []
    for f in range(14):
        d = np.full((480, 640), 9.0, np.float32)
        d[100:400, 200:280] = 5.0
        boxes, kps = [[200.0, 100.0, 280.0, 400.0]], [kp((215, 150), (265, 150), (220, 260), (260, 260))]
        if f == 8:
            d[90:420, 235:325] = 4.4
            boxes = [[200.0, 100.0, 262.0, 400.0], [235.0, 90.0, 325.0, 420.0]]
            kps = [kp((215, 150), (250, 150), (240, 260), (255, 260)),
                   kp((250, 140), (310, 140), (255, 280), (305, 280))]
        b, k = np.asarray(boxes, np.float32), np.stack(kps)
        xyz = person_xyz(b, k, d, K)
        if f == 8:
            assert xyz[0, 2] == pytest.approx(5.0) and xyz[1, 2] == pytest.approx(4.4)
        target_ids.append(ids_of(tr.update(dets(f, b, kpts=k, xyz=xyz))).get(0))
    assert target_ids == [1] * 14


def test_appearance_a_max_is_seconds_of_the_frame_clock():
    """A_max = 1.5 s (REGROUP's person tracker: 30 frames at 20 fps): a person gone 2 s
    comes back under a new id at 5 Hz (10 frames) and at 20 fps (40 frames); 30 frames
    whatever the rate kept the id for 6 s at 5 Hz."""
    for fps, gone in ((5.0, 10), (20.0, 40)):
        tr = make_tracker(settings_for("appearance"))
        e = np.ones((1, 8), np.float32) / np.sqrt(8)
        clock = lambda k: Frame(index=k, t=k / fps, bgr=np.zeros((1, 1, 3), np.uint8))  # noqa: E731
        before = set()
        for k in range(5):
            before |= {t.id for t in tr.update(dets(k, [box(300, 240)], emb=e), clock(k))}
        for k in range(5, 5 + gone):
            tr.update(Detections.empty(k), clock(k))
        after = set()
        for k in range(5 + gone, 10 + gone):
            after |= {t.id for t in tr.update(dets(k, [box(300, 240)], emb=e), clock(k))}
        assert before and after and not (before & after), fps


def test_score_quantiles_are_the_quantiles_of_the_scores_seen():
    from edge_app.tracking.score_scale import ScoreQuantiles
    q = ScoreQuantiles()
    assert q.quantile(0.5) == 0.0 and q.threshold(0.3, 0.7, min_count=1) == 0.7   # nothing seen: fallback
    q.add(np.array([0.95, 0.5, 0.99, 0.97]))
    q.add(np.array([0.96]))
    assert q.count == 5
    assert q.quantile(0.0) == 0.5 and q.quantile(0.2) == 0.95 and q.quantile(0.5) == 0.96
    assert q.quantile(1.0) == 0.99
    assert q.threshold(0.2, 0.7, min_count=6) == 0.7 and q.threshold(0.2, 0.7, min_count=5) == 0.95
    q.reset()
    assert q.count == 0


def test_bytetrack_quantile_thresholds_do_not_depend_on_the_score_scale():
    """The same scene with the scores above the low threshold (0.1) squeezed into [0.1, 0.55]
    (another detector's scale, same ranking): absolute thresholds start no track at all,
    quantile thresholds give the same tracks (score fusion off: it multiplies by the score)."""
    frames = rich_scene(seed=3)

    def squeeze(v):
        return np.where(v >= 0.1, 0.1 + 0.5 * (v - 0.1), v).astype(np.float32)

    squeezed = [dataclasses.replace(d, scores=squeeze(d.scores)) for d in frames]

    def run(s, seq):
        tr = make_tracker(s)
        return [[(t.id, t.det_index) for t in tr.update(d)] for d in seq]

    absolute = settings_for("bytetrack", fuse_score=False)
    assert sum(map(len, run(absolute, frames))) > 50
    assert sum(map(len, run(absolute, squeezed))) == 0
    quantile = settings_for("bytetrack", fuse_score=False, threshold_scale="quantile", quantile_min_count=1)
    assert run(quantile, squeezed) == run(quantile, frames)
    assert sum(map(len, run(quantile, frames))) > 50


def test_appearance_birth_quantile_starts_tracks_only_from_the_higher_scores():
    """A person detected at 0.8-0.9 from frame 0 and one entering at frame 3 at 0.2 (the
    lowest scores of the run): with birth_quantile 0.5 only the first gets a track; a
    low-score detection still continues the first person's track; without the rule both do."""
    rng = np.random.default_rng(1)
    looks = unit(rng, 2)

    def frame(f):
        b, sc, e = [box(400 - 2 * f, 200)], [0.8 + 0.01 * (f % 5)], [looks[1]]
        if f >= 8:
            sc[0] = 0.25  # the tracked person's detection drops to a low score: still tracked
        if f >= 3:
            b, sc, e = b + [box(100 + 2 * f, 200)], sc + [0.2], e + [looks[0]]
        return dets(f, b, sc, e)

    tr = make_tracker(settings_for("appearance", birth_quantile=0.5, birth_min_count=3, n_init=1))
    reported = [sorted(t.det_index for t in tr.update(frame(f))) for f in range(12)]
    assert all(r == [0] for r in reported), reported
    plain = make_tracker(settings_for("appearance", n_init=1))
    reported = [sorted(t.det_index for t in plain.update(frame(f))) for f in range(12)]
    assert reported[-1] == [0, 1]


def test_appearance_reports_a_confirmed_track_on_its_prediction_for_report_coasting_s():
    """A person walking right is missed in frames 5 and 6 (and 9-12): with report_coasting_s
    0.4 at 5 Hz (2 frames) the track is reported on its prediction (det_index None, the box
    ahead of the last detection, same id) in frames 5-6 and 9-10, not in 11-12."""
    rng = np.random.default_rng(2)
    look = unit(rng, 1)
    tr = make_tracker(settings_for("appearance", report_coasting_s=0.4))
    out = []
    for f in range(14):
        seen = f not in (5, 6, 9, 10, 11, 12)
        d = dets(f, [box(100 + 10 * f, 200)] if seen else np.zeros((0, 4)), None, look if seen else None)
        out.append(tr.update(d, Frame(index=f, t=f * 0.2, bgr=None)))
    ids = {t.id for o in out for t in o}
    assert len(ids) == 1
    for f in (5, 6, 9, 10):
        (t,) = out[f]
        assert t.det_index is None and t.time_since_update > 0
        assert abs((t.box[0] + t.box[2]) / 2 - (100 + 10 * f)) < 6
    assert out[11] == [] and out[12] == [] and out[13][0].det_index == 0
    plain = make_tracker(settings_for("appearance"))
    assert [len(plain.update(dets(f, [box(100 + 10 * f, 200)] if f != 5 else np.zeros((0, 4)), None,
                                  look if f != 5 else None))) for f in range(7)][5] == 0


def _painted(boxes_colours, shape=(480, 640)):
    """A grey frame with each box filled in its BGR colour."""
    img = np.full((*shape, 3), 128, np.uint8)
    for b, c in boxes_colours:
        x1, y1, x2, y2 = (int(round(v)) for v in b)
        img[y1:y2, x1:x2] = c
    return img


def _red_and_blue(colour_weight):
    """A (red) and B (blue) stand side by side for 6 frames with CNN descriptors at cosine
    distance 0.15 from each other, are both missed for 2 frames, then one person comes back
    between them, red, with a descriptor nearer B's (distance ~0.01 against ~0.09 to A's).
    Returns (id reported for the returning person, A's id, B's id, the tracker)."""
    rng = np.random.default_rng(5)
    e_a = unit(rng)[0]
    r = unit(rng)[0]
    r -= (r @ e_a) * e_a
    r /= np.linalg.norm(r)
    e_b = 0.85 * e_a + np.sqrt(1 - 0.85 ** 2) * r           # cos(A, B) = 0.85
    e_d = e_a + 3.0 * e_b
    e_d /= np.linalg.norm(e_d)
    assert 1 - e_d @ e_b < 0.03 and 1 - e_d @ e_a > 0.06     # the CNN prefers B
    red, blue = (0, 0, 220), (220, 60, 0)
    tr = make_tracker(settings_for("appearance", colour_weight=colour_weight))
    ids = {}
    for f in range(9):
        if f < 6:
            b = [box(200, 240), box(262, 240)]
            d = dets(f, b, None, [e_a, e_b])
            img = _painted([(b[0], red), (b[1], blue)])
        elif f < 8:
            d, img = dets(f, np.zeros((0, 4))), _painted([])
        else:
            b = [box(231, 240)]
            d, img = dets(f, b, None, [e_d]), _painted([(b[0], red)])
        out = tr.update(d, Frame(index=f, t=f * 0.2, bgr=img))
        if f == 5:
            ids = ids_of(out)
    return ids_of(out)[0], ids[0], ids[1], tr


def test_appearance_colour_weight_tells_apart_people_the_cnn_confuses():
    """With colour_weight the returning red person continues the red track although its CNN
    descriptor is nearer the blue one's; with the CNN alone it takes the blue track."""
    back, a, b, _ = _red_and_blue(0.0)
    assert back == b
    back, a, b, tr = _red_and_blue(0.5)
    assert back == a
    # the gallery and Track.embedding stay CNN descriptors (unit length, the CNN's size), not the joined vectors
    g = tr.gallery(a)
    assert g.shape == (7, DIM) and np.allclose(np.linalg.norm(g, axis=1), 1, atol=1e-5)
    (t,) = [t for t in tr.update(dets(9, [box(231, 240)], None, g[-1:]), Frame(index=9, t=1.8, bgr=_painted([])))]
    assert t.embedding.shape == (DIM,) and abs(np.linalg.norm(t.embedding) - 1) < 1e-5


def test_appearance_colour_without_an_image_is_no_colour_match():
    """No image (det.txt evaluation): the colour part is zero, the tracker still tracks, and
    the tracker says it reads images only when colour_weight > 0."""
    look = unit(np.random.default_rng(3))
    tr = make_tracker(settings_for("appearance", colour_weight=0.15))
    assert tr.reads_image and not make_tracker(settings_for("appearance")).reads_image
    out = [tr.update(dets(f, [box(100 + 5 * f, 200)], None, look)) for f in range(6)]
    assert {t.id for o in out for t in o} == {1} and len(out[-1]) == 1


def test_appearance_colour_on_a_frame_with_nobody_detected():
    """A frame with no detection (its descriptors an empty [0, D] array, its image given) with
    colour_weight on: the track coasts through it and is continued after (it raised a reshape
    error on the empty colour array, e.g. on the demo's first frames)."""
    look = unit(np.random.default_rng(4))
    tr = make_tracker(settings_for("appearance", colour_weight=0.15))
    ids = set()
    for f in range(8):
        b = [] if f == 4 else [box(100 + 5 * f, 200)]
        img = _painted([(bb, (0, 0, 220)) for bb in b])
        out = tr.update(dets(f, np.reshape(b, (-1, 4)), None, look if b else np.zeros((0, DIM))),
                        Frame(index=f, t=f * 0.2, bgr=img))
        ids |= {t.id for t in out}
    assert ids == {1} and len(out) == 1
