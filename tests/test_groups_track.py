"""Crowd indication (CIF), group tracking and the per-frame group pipeline on hand-built scenes."""
import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from edge_app.groups import CrowdIndicator, GroupPipeline, GroupSettings, GroupTracker
from edge_app.groups.track import BoxKalmanFilter, group_descriptor
from edge_app.tracking.xyah_filter import XyahFilter
from edge_app.types import Track

IMAGE = (640, 360)
W, H, BOTTOM = 40.0, 120.0, 300.0


def person(pid, x1, embedding=None, height=H, bottom=BOTTOM):
    return Track(id=pid, box=np.array([x1, bottom - height, x1 + W, bottom]), score=1.0,
                 embedding=embedding)


def with_track(settings, **kw):
    return dataclasses.replace(settings, track=dataclasses.replace(settings.track, **kw))


def with_crowd(settings, **kw):
    return dataclasses.replace(settings, crowd=dataclasses.replace(settings.crowd, **kw))


@pytest.fixture
def settings():
    return GroupSettings()


# --------------------------------------------------------------------------- CIF

def test_cif_is_the_largest_width_connected_cluster(settings):
    crowd = CrowdIndicator(settings)
    # Four abreast (gaps 10 px) plus one far away; heights differ so Algorithm 1 would split
    # them, but the CIF uses D_w alone.
    boxes = np.array([[100, 180, 140, 300], [150, 240, 190, 300], [200, 180, 240, 300],
                      [250, 100, 290, 300], [600, 180, 630, 300]], float)
    assert crowd.cif(boxes) == 4
    assert crowd.cif(boxes[:1]) == 1
    assert crowd.cif(np.zeros((0, 4))) == 0
    groups, kept, crowded, cif = crowd.assign([1, 2, 3, 4, 5], boxes, [[0, 1]], window=10)
    assert cif == 4 and crowded
    with pytest.raises(ValueError, match="5 track ids for 4 boxes"):
        crowd.assign([1, 2, 3, 4, 5], boxes[:4], [], window=10)


def stamp(k, fps=20.0):
    return SimpleNamespace(t=k / fps)


def run(pipe, frames, fps=20.0, start=0):
    """``frames``: lists of tracks; returns per frame (crowded, sorted member lists, ids)."""
    out = []
    for k, tracks in enumerate(frames, start):
        groups, _, crowded = pipe.update(tracks, IMAGE, stamp(k, fps))
        out.append((crowded, sorted(g.members for g in groups), {tuple(g.members): g.id for g in groups}))
    return out


def test_a_lower_id_joining_a_group_stays_in_it_when_crowded(settings):
    """Issue 17: {5, 7} for 9 frames, then {3, 5, 7}, then a crowded frame. Labelled by the
    smallest member's id, 5 and 7 voted for label 5 and person 3 for label 3, so 3 was
    dropped; by group-track id all three held the same track."""
    pipe = GroupPipeline(settings)
    other = person(9, 400, height=60)  # in view, never grouped (height ratio 0.5)
    pair = [person(5, 100), person(7, 150), other]
    trio = [person(3, 200), person(5, 100), person(7, 150), other]
    log = run(pipe, [pair] * 9 + [trio])
    assert not any(c for c, _, _ in log)
    gid = log[2][2][(5, 7)]
    assert log[-1][2] == {(3, 5, 7): gid}
    # Crowded: 9 stands right beside 3 (D_w links all four) but is not in the group.
    crowded = [person(3, 200), person(5, 100), person(7, 150), person(9, 250, height=60)]
    (c, members, ids), = run(pipe, [crowded], start=10)
    assert c and members == [[3, 5, 7]] and ids == {(3, 5, 7): gid}


def test_two_groups_sharing_their_smallest_member_stay_two_when_crowded(settings):
    """Issue 17: {1, 2}, then {1, 3}, then a crowded frame whose per-frame grouping is
    {2, 4}. Labelled by the smallest member, both groups were label 1: {1, 2, 3} came out
    and 4 was dropped. By group-track id: 1 and 3 keep their track; 2 keeps the first
    track and 4, new, joins the group 2 is in."""
    pipe = GroupPipeline(settings)
    first = [person(2, 100), person(1, 150), person(3, 500)]
    second = [person(2, 400), person(1, 150), person(3, 200)]  # the union box jumps: a new track
    log = run(pipe, [first] * 5 + [second] * 5)
    a, b = log[4][2][(1, 2)], log[9][2][(1, 3)]
    assert a != b
    # 4 2 1 3 abreast: CIF 4. Heights: 2 and 4 alike (grouped), 1 and 3 unlike anyone.
    crowded = [person(4, 50), person(2, 100), person(1, 150, height=84), person(3, 200, height=59)]
    (c, members, ids), = run(pipe, [crowded], start=10)
    assert c and members == [[1, 3], [2, 4]]
    assert ids[(1, 3)] == b and ids[(2, 4)] == a


def test_a_pair_that_forms_inside_a_crowd_is_grouped(settings):
    """Frames without a group are not a group a person held (the authors' code): in a crowd,
    two people with no group history keep this frame's grouping. Counting 'no group' as a
    label, the hotel-still scene never reported its one true pair (crowded in all its frames).
    Once the pair is a confirmed group track (3 frames at 20 fps), frames in which the crowd
    hides it from Algorithm 1 keep it."""
    pipe = GroupPipeline(settings)
    tall = [person(1, 0), person(2, 50)]
    short = [person(3, 100, height=60), person(4, 150, height=80)]  # 3 and 4 never pair
    crowd = tall + short
    pipe.detector.detect = lambda *a, **k: []  # noqa: E731  (nobody grouped per frame)
    assert all(c and m == [] for c, m, _ in run(pipe, [crowd] * 5))
    pipe.detector.detect = lambda *a, **k: [np.array([0, 1])]  # noqa: E731
    out = run(pipe, [crowd] * 3, start=5)
    assert all(c for c, _, _ in out) and pipe.last_detected == [[1, 2]]
    assert [m for _, m, _ in out] == [[], [], [[1, 2]]]  # confirmed at its third frame
    pipe.detector.detect = lambda *a, **k: []  # noqa: E731
    for k in (8, 9):
        (c, members, _), = run(pipe, [crowd], start=k)
        assert c and pipe.last_detected == [[1, 2]] and members == [[1, 2]]


def test_a_one_frame_grouping_is_not_frozen_into_the_crowd(settings):
    """The crowd history holds the confirmed group tracks a person was reported in. At
    2.5 Hz a pair grouped in one frame only (a tentative track, reported nowhere) is not
    kept by the next crowded frame; a pair grouped in two consecutive frames (confirmed) is.
    Before, the tentative track's id entered the history and the one-frame grouping was
    kept: on hotel (still camera) the crowd rule added 43 false-positive group frames."""
    for frames_grouped, kept in ((1, False), (2, True)):
        pipe = GroupPipeline(settings)
        crowd = [person(1, 0), person(2, 50, height=60), person(3, 100, height=80), person(4, 150, height=100)]
        pipe.detector.detect = lambda *a, **k: [np.array([0, 1])]  # noqa: E731
        run(pipe, [crowd] * frames_grouped, fps=2.5)
        pipe.detector.detect = lambda *a, **k: []  # noqa: E731  (the crowd hides the pair)
        (c, members, _), = run(pipe, [crowd], fps=2.5, start=frames_grouped)
        assert c and (pipe.last_detected == [[1, 2]]) == kept and (members == [[1, 2]]) == kept, frames_grouped


def _pair_then_a_newcomer_pair_merged_by_a_crowd(settings, method="regroup"):
    """At 2.5 Hz: {1, 2} confirmed; {3, 4} grouped once (its track tentative), then a crowded
    frame in which the per-frame detector merges both pairs (their boxes overlap)."""
    pipe = GroupPipeline(dataclasses.replace(settings, method=method))
    pair = [person(1, 0), person(2, 50)]
    pipe.detector.detect = lambda *a, **k: [np.array([0, 1])]  # noqa: E731
    log = run(pipe, [pair] * 3, fps=2.5)
    gid = log[-1][2][(1, 2)]
    apart = pair + [person(3, 500), person(4, 550)]
    pipe.detector.detect = lambda *a, **k: [np.array([0, 1]), np.array([2, 3])]  # noqa: E731
    run(pipe, [apart], fps=2.5, start=3)
    abreast = pair + [person(3, 100), person(4, 150)]
    pipe.detector.detect = lambda *a, **k: [np.array([0, 1, 2, 3])]  # noqa: E731
    (c, members, ids), = run(pipe, [abreast], fps=2.5, start=4)
    return c, pipe.last_detected, members, ids, gid


def test_newcomers_do_not_enlarge_a_kept_group_in_a_crowd(settings):
    """zara01 (still camera) trace: two true pairs walk abreast; the second pair's track was
    not yet confirmed, so in the crowded frame its people had no group-track id, and the
    per-frame detector had merged the pairs. Joining "the kept group most mates hold" glued
    them into one track (an FP and two misses per frame, for frames on end). In a crowd the
    per-frame links are what is unreliable: newcomers group only among themselves, and the
    kept pair keeps its members and id."""
    c, detected, members, ids, gid = _pair_then_a_newcomer_pair_merged_by_a_crowd(settings)
    assert c and sorted(detected) == [[1, 2], [3, 4]]
    assert members == [[1, 2], [3, 4]] and ids[(1, 2)] == gid  # {3, 4}: its second hit confirms it


def test_newcomers_join_a_kept_group_with_the_metric_detector(settings):
    """The metric variant's links come from positions, not from the overlapping boxes that make
    the frame crowded: a newcomer its links join to a kept group joins it (``newcomers_metric``
    'join'); the earlier rule stays available to image-space REGROUP as 'join'."""
    c, detected, members, ids, gid = _pair_then_a_newcomer_pair_merged_by_a_crowd(settings, "regroup-metric")
    assert c and detected == [[1, 2, 3, 4]] and ids == {(1, 2, 3, 4): gid}
    joined = with_crowd(settings, newcomers="join")
    c, detected, _, ids, gid = _pair_then_a_newcomer_pair_merged_by_a_crowd(joined)
    assert detected == [[1, 2, 3, 4]] and ids == {(1, 2, 3, 4): gid}


def test_the_history_is_t_seconds_of_past_frames(settings):
    """T = 0.5 s: 10 frames at 20 fps, 2 at 2.5 Hz. A pair seen together 3 frames earlier
    is kept at 20 fps and not at 2.5 Hz (it was 10 frames, 4 s, at 2.5 Hz before)."""
    for fps, kept in ((20.0, True), (2.5, False)):
        pipe = GroupPipeline(with_track(settings, n_init_s=0.0))
        pair = [person(1, 0), person(2, 50), person(3, 400), person(4, 450)]
        run(pipe, [pair], fps)
        apart = [person(1, 0), person(2, 300), person(3, 400), person(4, 450)]
        run(pipe, [apart] * 2, fps, start=1)
        crowd = [person(1, 0), person(2, 50, height=60), person(3, 100, height=60), person(4, 150, height=30)]
        pipe.detector.detect = lambda *a, **k: []  # noqa: E731
        (c, members, _), = run(pipe, [crowd], fps, start=3)
        assert c and ([1, 2] in members) == kept and [3, 4] in members, fps


# --------------------------------------------------------------------------- tracker

def test_new_tracker_starts_at_id_one_and_confirms_after_n_init_seconds(settings):
    """n_init = 0.15 s (the paper's 3 consecutive frames at 20 fps): 3 frames at 20 fps, and
    at 5 Hz and 2.5 Hz, where 0.15 s is less than one frame, 2: never at the first detection
    (it shows no persistence; before, a one-frame group was reported at once)."""
    for period, shown in ((0.05, [0, 0, 1, 1]), (0.2, [0, 1, 1, 1]), (0.4, [0, 1, 1, 1])):
        for _ in range(2):
            tracker = GroupTracker(settings)
            outs = [tracker.update([[1, 2]], [person(1, 100), person(2, 150)], period_s=period)
                    for _ in range(4)]
            assert [len(o) for o in outs] == shown, period
            assert outs[2][0].id == 1 and outs[2][0].members == [1, 2]
            np.testing.assert_allclose(outs[2][0].box, [100, BOTTOM - H, 190, BOTTOM])


def test_confirmation_hits_keep_a_floor_of_two():
    from edge_app.groups.track import confirmation_hits
    assert [confirmation_hits(0.15, p) for p in (1 / 60, 0.05, 0.2, 0.4, 1.0)] == [9, 3, 2, 2, 2]
    assert confirmation_hits(1.2, 0.4) == 3  # an old config's n_init 3 at 2.5 Hz does what it did
    assert confirmation_hits(0.05, 0.4) == 1 and confirmation_hits(0.0, 0.05) == 1  # one paper frame


def test_empty_frames_give_no_groups(settings):
    tracker = GroupTracker(settings)
    assert tracker.update([], []) == []
    with pytest.raises(ValueError, match=r"\[7\]"):
        tracker.update([[1, 7]], [person(1, 100)])


def test_group_of_three_that_loses_a_member_keeps_its_id(settings):
    tracker = GroupTracker(settings)
    three = [person(1, 100), person(2, 150), person(3, 200)]
    for _ in range(4):
        out = tracker.update([[1, 2, 3]], three)
    gid = out[0].id
    for k in range(4):  # person 3 walks off to the right, the group box shrinks by a third
        out = tracker.update([[1, 2]], [person(1, 100), person(2, 150), person(3, 300 + 50 * k)])
        assert [g.id for g in out] == [gid] and out[0].members == [1, 2]
    out = tracker.update([[1, 2, 4]], [person(1, 100), person(2, 150), person(4, 200)])  # someone joins
    assert [g.id for g in out] == [gid] and out[0].members == [1, 2, 4]


def test_motion_alone_keeps_two_moving_groups_apart(settings):
    """No shared members to lean on (person ids change every frame): Kalman + Hungarian."""
    tracker = GroupTracker(with_track(settings, member_matching=False))
    pid = iter(range(1, 1000))
    ids_seen = []
    for k in range(12):
        a, b, c, d = next(pid), next(pid), next(pid), next(pid)
        tracks = [person(a, 50 + 8 * k), person(b, 100 + 8 * k), person(c, 500 - 8 * k), person(d, 550 - 8 * k)]
        out = tracker.update([[a, b], [c, d]], tracks, period_s=0.05)
        if out:
            ids_seen.append(sorted((g.box[0] < 320, g.id) for g in out))
    assert len(ids_seen) == 10  # confirmed from the third frame on (20 fps)
    assert all(s == ids_seen[0] for s in ids_seen)
    assert {i for _, i in ids_seen[0]} == {1, 2}


def _swap_scene(tracker, e1, e2):
    """Groups A (looks like e1) at x = 100 and B (e2) at x = 130, then a frame in which
    the e2 group is nearer A's place and the e1 group nearer B's."""
    for _ in range(3):
        out = tracker.update([[1, 2], [3, 4]], [person(1, 100, e1), person(2, 150, e1),
                                                person(3, 130, e2), person(4, 180, e2)], period_s=0.05)
    ids = {tuple(g.members): g.id for g in out}
    out = tracker.update([[5, 6], [7, 8]], [person(5, 118, e1), person(6, 168, e1),
                                            person(7, 112, e2), person(8, 162, e2)], period_s=0.05)
    return ids, {tuple(g.members): g.id for g in out}


def test_appearance_decides_first_and_motion_takes_the_rest(settings):
    """Eq. 2 as the paper orders it. Mixing c = 0.5 m + 0.5 a (m up to 9.5, a up to 0.9)
    let motion overrule a clear appearance difference: the groups swapped ids."""
    s = with_track(settings, member_matching=False)
    e1 = np.array([1.0, 0.0])
    e2 = np.array([0.5, np.sqrt(0.75)])  # cosine distance 0.5 to e1: non-negative features
    before, after = _swap_scene(GroupTracker(s), e1, e2)
    assert after == {(5, 6): before[(1, 2)], (7, 8): before[(3, 4)]}
    # Without descriptors, motion alone: the nearer track wins
    before, after = _swap_scene(GroupTracker(s), None, None)
    assert after == {(5, 6): before[(3, 4)], (7, 8): before[(1, 2)]}


def test_appearance_gate_rejects_a_different_looking_group(settings):
    """tau2 for L2-normalised re-ID descriptors: a group at a cosine distance of 0.5 (two
    different people's non-negative features) is not the same group; 0.9 let it through."""
    s = with_track(settings, member_matching=False)
    e1, e2 = np.array([1.0, 0.0]), np.array([0.5, np.sqrt(0.75)])
    tracker = GroupTracker(s)
    for _ in range(3):
        out = tracker.update([[1, 2]], [person(1, 100, e1), person(2, 150, e1)], period_s=0.05)
    assert [g.id for g in out] == [1]
    far_other = [person(5, 400, e2), person(6, 450, e2)]  # outside the motion gate as well
    assert tracker.update([[5, 6]], far_other, period_s=0.05) == []
    assert tracker.tracks[-1].id == 2 and not tracker.tracks[-1].confirmed


def test_group_descriptor_is_the_sum_of_this_frames_member_descriptors():
    """Eq. 7: this frame's descriptors (rows by det_index), not what the person tracker
    reports as its embedding (the appearance tracker reports its best gallery match)."""
    e = np.eye(3)
    members = [Track(id=1, box=np.zeros(4), score=1.0, det_index=0, embedding=e[2]),
               Track(id=2, box=np.zeros(4), score=1.0, det_index=2, embedding=e[2])]
    this_frame = np.array([e[0], [9.0, 9.0, 9.0], 2.0 * e[1]])
    np.testing.assert_allclose(group_descriptor(members, this_frame), (e[0] + e[1]) / np.sqrt(2))
    np.testing.assert_allclose(group_descriptor(members, None), e[2])
    assert group_descriptor([Track(id=3, box=np.zeros(4), score=1.0)], None) is None


def test_group_track_lives_a_max_seconds(settings):
    """A_max = 1 s: 5 frames at 5 Hz, 20 at 20 fps (100 frames whatever the rate before)."""
    for period, frames in ((0.2, 5), (0.05, 20)):
        tracker = GroupTracker(with_track(settings, max_age_s=1.0))
        for _ in range(3):
            tracker.update([[1, 2]], [person(1, 100), person(2, 150)], period_s=period)
        for _ in range(frames):
            tracker.update([], [], period_s=period)
        assert [t.id for t in tracker.tracks] == [1]  # coasting, still kept
        out = tracker.update([[1, 2]], [person(1, 100), person(2, 150)], period_s=period)
        assert [g.id for g in out] == [1]  # back within A_max: same id, confirmed at once
        for _ in range(frames + 1):
            tracker.update([], [], period_s=period)
        assert tracker.tracks == [], period


def _a_new_pair_where_a_pair_left(tracker, period=0.4):
    """zara01's pattern at 2.5 Hz: pair {1, 2} walks, is lost for 2 frames, and pair {3, 4}
    (nobody of the first) is seen where the coasting track predicts {1, 2}."""
    for k in range(3):
        tracker.update([[1, 2]], [person(1, 100 + 10 * k), person(2, 150 + 10 * k)], period_s=period)
    for _ in range(2):
        tracker.update([], [], period_s=period)
    return [tracker.update([[3, 4]], [person(3, 150 + 10 * k), person(4, 200 + 10 * k)], period_s=period)
            for k in range(5, 7)]


def test_a_coasting_track_may_take_over_a_new_pair_by_default(settings):
    """The default (the figures' tracker): the coasting confirmed track 1 takes the new pair at its
    first frame (the identity error that MOTA does not count)."""
    first, second = _a_new_pair_where_a_pair_left(GroupTracker(settings))
    assert [(g.id, g.members) for g in first] == [(1, [3, 4])]


def test_motion_needs_a_shared_member_keeps_a_coasting_track_off_a_new_pair(settings):
    """motion_needs_member: the new pair starts its own track (tentative at its first frame,
    confirmed at its second as any new group), and track 1 keeps coasting for {1, 2}."""
    tracker = GroupTracker(with_track(settings, motion_needs_member=True))
    first, second = _a_new_pair_where_a_pair_left(tracker)
    assert first == [] and [(g.id, g.members) for g in second] == [(2, [3, 4])]
    assert sorted((t.id, t.confirmed, sorted(t.members)) for t in tracker.tracks) == \
        [(1, True, [1, 2]), (2, True, [3, 4])]
    # a member in common is still enough for the motion stage (member stage off to show it)
    tracker = GroupTracker(with_track(settings, motion_needs_member=True, member_matching=False))
    for k in range(3):
        tracker.update([[1, 2]], [person(1, 100 + 10 * k), person(2, 150 + 10 * k)], period_s=0.4)
    tracker.update([], [], period_s=0.4)
    out = tracker.update([[2, 5]], [person(2, 180), person(5, 230)], period_s=0.4)
    assert [(g.id, g.members) for g in out] == [(1, [2, 5])]


def test_kalman_noise_follows_elapsed_time(settings):
    """DeepSORT's weights are per frame at 20 fps. A second of coasting leaves the same
    velocity uncertainty at 5 Hz as at 20 fps, and about the same position uncertainty;
    per-frame noise made it 4x the variance per second at 20 fps."""
    kf = BoxKalmanFilter(settings.track)
    z = np.array([320.0, 240.0, 0.5, 120.0])
    spread = {}
    for period in (0.05, 0.2):
        mean, cov = kf.initiate(z)
        for _ in range(round(1.0 / period)):
            mean, cov = kf.predict(mean, cov, period)
        spread[period] = np.diag(cov)
    np.testing.assert_allclose(spread[0.05][4:], spread[0.2][4:], rtol=1e-9)
    np.testing.assert_allclose(spread[0.05][:4], spread[0.2][:4], rtol=0.1)
    # At the paper's 20 fps one step is DeepSORT's filter exactly (velocities per second).
    xyah = XyahFilter(settings.track.std_weight_position, settings.track.std_weight_velocity)
    m0, c0 = xyah.initiate(z[None])
    m1, c1 = xyah.predict(m0, c0)
    mean, cov = kf.predict(*kf.initiate(z), 0.05)
    per_s = np.r_[np.ones(4), np.full(4, 20.0)]
    np.testing.assert_allclose(cov, c1[0] * np.outer(per_s, per_s), rtol=1e-9)


# --------------------------------------------------------------------------- pipeline

def _crossing(settings, frames=30):
    """Pair A (1, 2) walks right, pair B (3, 4) walks left at the same depth; they cross."""
    pipe = GroupPipeline(settings)
    log = []
    for k in range(frames):
        xa, xb = 20 + 18 * k, 560 - 18 * k
        tracks = [person(1, xa), person(2, xa + 50), person(3, xb), person(4, xb + 50)]
        groups, person_group, crowded = pipe.update(tracks, IMAGE)
        log.append((crowded, {tuple(g.members): g.id for g in groups}, person_group))
    return log


def test_crowd_crossing_switches_cif_on_and_keeps_group_ids(settings):
    log = _crossing(settings)
    crowded = [c for c, _, _ in log]
    assert any(crowded) and not crowded[0] and not crowded[-1]
    before = log[5][1]
    assert set(before) == {(1, 2), (3, 4)}
    for c, by_members, _ in log[3:]:
        assert by_members == before  # the same two groups, same ids, through the crossing
    assert log[-1][2] == {1: before[(1, 2)], 2: before[(1, 2)], 3: before[(3, 4)], 4: before[(3, 4)]}


def test_without_cif_the_crossing_merges_the_pairs(settings):
    log = _crossing(with_crowd(settings, eta=100))
    assert not any(c for c, _, _ in log)
    per_frame = [set(m) for _, m, _ in log]
    assert any((1, 2, 3, 4) in m for m in per_frame)


def test_pipeline_handles_empty_and_single_frames(settings):
    pipe = GroupPipeline(settings)
    assert pipe.update([], IMAGE) == ([], {}, False)
    assert pipe.update([person(1, 100)], IMAGE) == ([], {}, False)
    off = GroupPipeline(dataclasses.replace(settings, enabled=False))
    assert off.update([person(1, 100), person(2, 150)], IMAGE) == ([], {}, False)
