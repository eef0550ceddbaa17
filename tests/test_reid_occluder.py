"""A close target hidden by someone who steps in front of it (reid.evidence occluder_ratio):
the one who hid it stands inside any gate around the target, but its box is much larger."""
import numpy as np

from edge_app.reid.settings import ReIDSettings, TargetSettings
from edge_app.reid.target import LOST, REIDENTIFIED, TargetStateMachine
from edge_app.types import Track

IMG = (480, 640, 3)


def person(i, x1, x2, det=0):
    """Cut by the image's top and bottom: a person about 1 m from a camera at person height."""
    return Track(id=i, box=np.array([x1, 0.0, x2, 480.0]), score=0.9, det_index=det)


def _hide_close_target(sm):
    """The target (140 px wide) stands mid-image from t 0 to 1 s, then is hidden (unmatched)."""
    for k in range(11):
        t = 0.2 * k
        a = person(1, 250.0, 390.0, 0 if t <= 1.0 else None)
        if k == 0:
            sm.select(1, [a])
        sm.step([a], IMG, False, t=t)


def test_the_person_who_stepped_in_front_of_a_close_target_is_not_handed_it():
    """After the loss a new track 285 px wide (2x the target's width: nearer the camera) stands
    where the target was, alone in the gate: with occluder_ratio 0 (off) it was handed the
    target (a wrong re-identification); at 1.5 it is refused, and once it has walked out at a side
    the target coming out where it was hidden (150 px wide) is handed over."""
    outcomes = {}
    for ratio in (0.0, 1.5):
        sm = TargetStateMachine(ReIDSettings(target=TargetSettings(calibration=False, occluder_ratio=ratio)),
                                track_lifetime_s=0.0)
        _hide_close_target(sm)
        for k in range(2):
            sm.step([person(9, 166.0, 451.0)], IMG, False, t=2.4 + 0.2 * k)
        outcomes[ratio] = (sm.state, sm.target_id, dict(sm.rejected))
        if ratio:   # the one in front walks out at the left side; the target comes out
            sm.step([person(9, 0.0, 230.0)], IMG, False, t=2.8)
            for k in range(2):
                sm.step([person(10, 245.0, 395.0)], IMG, False, t=3.0 + 0.2 * k)
            assert sm.state == REIDENTIFIED and sm.target_id == 10
    assert outcomes[0.0][:2] == (REIDENTIFIED, 9)
    state, tid, rejected = outcomes[1.5]
    assert state == LOST and tid == 1 and rejected.get("handover_occluder") == 2


def test_the_model_does_not_reidentify_the_one_who_stepped_in_front_soon_after_the_loss():
    """The model path: the same person in front (285 px wide), born inside the image after the
    loss and scored 0.99 alone (a look-alike the model takes for the target), was re-identified
    on its 3rd frame by the clear_candidate short cut with occluder_ratio 0; at 1.5 it is not
    (rejected as the occluder in every scored frame within occluder_s)."""
    for ratio, expect in ((0.0, REIDENTIFIED), (1.5, LOST)):
        sm = TargetStateMachine(ReIDSettings(target=TargetSettings(
            calibration=False, handover_s=0.0, link_s=0.0, occluder_ratio=ratio)), track_lifetime_s=0.0)
        _hide_close_target(sm)
        c = person(9, 166.0, 451.0)
        for k in range(5):
            t = 2.4 + 0.2 * k
            sm.apply_scores(sm.generation, {9: 0.99}, [c], t=t)
            sm.step([c], IMG, True, t=t)
        assert sm.state == expect, ratio
        if ratio:
            assert sm.rejected.get("occluder") == 4 and sm.target_id == 1   # each scored frame while lost
        else:
            assert sm.target_id == 9


def test_a_box_is_judged_by_its_height_unless_both_are_cut_by_the_top_or_bottom():
    """Uncut boxes: the width varies with the pose (ETH-Bahnhof: 32-54 px for one walker within a
    second), so a box 1.7 x as wide but as tall is no occluder, one 1.6 x as tall is; boxes cut by
    the image's top and bottom are judged by their width."""
    from edge_app.reid.evidence import Evidence

    ev = Evidence(TargetSettings())
    far = lambda x1, w, h: Track(id=5, box=np.array([x1, 200.0, x1 + w, 200.0 + h]), score=0.9,  # noqa: E731
                                 det_index=0)
    ev.observe(far(300.0, 32.0, 100.0), [], None, 0.0)
    assert not ev.occluder(far(300.0, 54.0, 104.0), IMG)
    assert ev.occluder(far(300.0, 40.0, 160.0), IMG)
    ev.observe(person(1, 250.0, 390.0), [], None, 1.0)
    assert ev.occluder(person(9, 166.0, 451.0), IMG) and not ev.occluder(person(10, 245.0, 395.0), IMG)
    assert not ev.occluder(person(9, 166.0, 451.0), None)   # no image: heights (both 480 px)


def test_a_track_is_judged_on_the_box_it_was_born_with():
    """A moving camera approaching a hidden walker makes its box grow over seconds (ETH-Bahnhof:
    1.6 x in 4.8 s): a track born as large as the target (100 px) whose box then grows to 1.7 x
    is no occluder; one born 1.6 x as tall is one in every frame (scored 0.99 alone: the model
    path, no motion rules)."""
    far = lambda i, h: Track(id=i, box=np.array([300.0, 200.0, 340.0, 200.0 + h]), score=0.9,  # noqa: E731
                             det_index=0)
    for born, expect in ((100.0, REIDENTIFIED), (160.0, LOST)):
        sm = TargetStateMachine(ReIDSettings(target=TargetSettings(
            calibration=False, handover_s=0.0, link_s=0.0, plausibility=False)), track_lifetime_s=0.0)
        for k in range(11):
            a = far(1, 100.0) if k <= 5 else Track(id=1, box=np.array([300.0, 200.0, 340.0, 300.0]), score=0.9,
                                                   det_index=None)
            if k == 0:
                sm.select(1, [a])
            sm.step([a], IMG, False, t=0.2 * k)
        for k in range(5):
            t = 2.4 + 0.2 * k
            c = far(9, born if k == 0 else 170.0)
            sm.apply_scores(sm.generation, {9: 0.99}, [c], t=t)
            sm.step([c], IMG, True, t=t)
        assert sm.state == expect, born


def test_a_track_born_as_the_occluder_that_shrinks_to_the_targets_size_is_a_candidate_again():
    """Made scene zara01: the tracker's track of the one who stepped in front (285 px wide) slid
    onto the target as it came out (150 px wide): once its box is the target's size it may be
    re-identified (scored 0.99 alone); while it is that large, or cut by a side of the image
    (its width says nothing), it may not."""
    for boxes, expect in (([(166.0, 451.0)] * 2 + [(245.0, 395.0)] * 5, REIDENTIFIED),
                          ([(166.0, 451.0)] * 2 + [(0.0, 230.0)] * 5, LOST)):
        sm = TargetStateMachine(ReIDSettings(target=TargetSettings(
            calibration=False, handover_s=0.0, link_s=0.0)), track_lifetime_s=0.0)
        _hide_close_target(sm)
        for k, (x1, x2) in enumerate(boxes):
            t = 2.4 + 0.2 * k
            c = person(9, x1, x2)
            sm.apply_scores(sm.generation, {9: 0.99}, [c], t=t)
            sm.step([c], IMG, True, t=t)
        assert sm.state == expect, boxes[-1]
