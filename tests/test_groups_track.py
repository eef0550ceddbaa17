"""Crowd indication (CIF), group tracking and the per-frame group pipeline on hand-built scenes."""
import dataclasses

import numpy as np
import pytest

from edge_app.groups import CrowdIndicator, GroupPipeline, GroupSettings, GroupTracker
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
    assignment, crowded, cif = crowd.update([1, 2, 3, 4, 5], boxes, [[0, 1]])
    assert cif == 4 and crowded
    with pytest.raises(ValueError, match="5 track ids for 4 boxes"):
        crowd.update([1, 2, 3, 4, 5], boxes[:4], [])


def test_crowded_mode_returns_the_most_frequent_label_of_the_last_t_frames(settings):
    crowd = CrowdIndicator(with_crowd(settings, history=4))
    far = np.array([[0, 180, 40, 300], [50, 180, 90, 300], [400, 180, 440, 300], [450, 180, 490, 300]], float)
    for _ in range(3):
        assignment, crowded, _ = crowd.update([1, 2, 3, 4], far, [[0, 1], [2, 3]])
        assert not crowded and assignment == {1: 1, 2: 1, 3: 3, 4: 3}
    close = np.array([[0, 180, 40, 300], [50, 180, 90, 300], [100, 180, 140, 300], [150, 180, 190, 300]], float)
    assignment, crowded, cif = crowd.update([1, 2, 3, 4], close, [[0, 1, 2, 3]])
    assert crowded and cif == 4
    assert assignment == {1: 1, 2: 1, 3: 3, 4: 3}  # history 3, 3, 3, 1 -> 3 for persons 3, 4
    for _ in range(6):  # a crowd longer than T: the kept label was recorded, so it holds
        assignment, _, _ = crowd.update([1, 2, 3, 4], close, [[0, 1, 2, 3]])
        assert assignment == {1: 1, 2: 1, 3: 3, 4: 3}
    assignment, crowded, _ = crowd.update([1, 2, 3, 4], far, [[0, 1], [2, 3]])
    assert not crowded and assignment == {1: 1, 2: 1, 3: 3, 4: 3}
    # Not crowded, the per-frame grouping goes straight through (here: nobody grouped).
    assignment, _, _ = crowd.update([1, 2, 3, 4], far, [])
    assert assignment == {1: None, 2: None, 3: None, 4: None}


def test_a_pair_that_forms_inside_a_crowd_is_grouped(settings):
    """Frames without a group are not a label a person held (the authors' code): in a crowd,
    two people with no group history keep this frame's grouping. Counting 'no group' as a
    label, the hotel-still scene never reported its one true pair (crowded in all its frames)."""
    crowd = CrowdIndicator(settings)
    close = np.array([[0, 180, 40, 300], [50, 180, 90, 300], [100, 180, 140, 300], [150, 180, 190, 300]], float)
    for _ in range(5):
        assignment, crowded, _ = crowd.update([1, 2, 3, 4], close, [])
        assert crowded and assignment == {1: None, 2: None, 3: None, 4: None}
    assignment, crowded, _ = crowd.update([1, 2, 3, 4], close, [[0, 1]])
    assert crowded and assignment == {1: 1, 2: 1, 3: None, 4: None}
    # kept and recorded: a one-frame split of the pair inside the crowd does not break it
    assignment, _, _ = crowd.update([1, 2, 3, 4], close, [])
    assert assignment == {1: 1, 2: 1, 3: None, 4: None}


# --------------------------------------------------------------------------- tracker

def test_new_tracker_starts_at_id_one_and_confirms_after_n_init(settings):
    for _ in range(2):
        tracker = GroupTracker(settings)
        outs = [tracker.update([[1, 2]], [person(1, 100), person(2, 150)]) for _ in range(4)]
        assert [len(o) for o in outs] == [0, 0, 1, 1]
        assert outs[2][0].id == 1 and outs[2][0].members == [1, 2]
        np.testing.assert_allclose(outs[2][0].box, [100, BOTTOM - H, 190, BOTTOM])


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
        out = tracker.update([[a, b], [c, d]], tracks)
        if out:
            ids_seen.append(sorted((g.box[0] < 320, g.id) for g in out))
    assert len(ids_seen) == 10  # confirmed from the third frame on
    assert all(s == ids_seen[0] for s in ids_seen)
    assert {i for _, i in ids_seen[0]} == {1, 2}


def test_appearance_gate_rejects_a_different_looking_group(settings):
    s = with_track(settings, member_matching=False)
    e1, e2 = np.eye(8)[0], np.eye(8)[1]  # orthogonal descriptors: cosine distance 1 > tau2 0.9
    tracker = GroupTracker(s)
    for _ in range(3):
        out = tracker.update([[1, 2]], [person(1, 100, e1), person(2, 150, e1)])
    assert [g.id for g in out] == [1]
    same_place_other_people = [person(5, 100, e2), person(6, 150, e2)]
    assert tracker.update([[5, 6]], same_place_other_people) == []  # a new, tentative track
    assert tracker.tracks[-1].id == 2 and not tracker.tracks[-1].confirmed
    # Without descriptors the appearance term is skipped and motion matches the old track.
    tracker = GroupTracker(s)
    for _ in range(3):
        tracker.update([[1, 2]], [person(1, 100), person(2, 150)])
    assert [g.id for g in tracker.update([[5, 6]], [person(5, 100), person(6, 150)])] == [1]


def test_group_track_is_deleted_after_max_age(settings):
    tracker = GroupTracker(with_track(settings, max_age=5))
    for _ in range(3):
        tracker.update([[1, 2]], [person(1, 100), person(2, 150)])
    for _ in range(5):
        tracker.update([], [])
    assert [t.id for t in tracker.tracks] == [1]  # coasting, still kept
    for _ in range(3):
        out = tracker.update([[1, 2]], [person(1, 100), person(2, 150)])
    assert [g.id for g in out] == [1]  # back within A_max: same id, confirmed at once
    for _ in range(6):
        tracker.update([], [])
    assert tracker.tracks == []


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
