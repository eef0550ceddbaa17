"""The per-identity target protocol (`edge-app eval target --seq`): loop schedule, visible
gt, scoring of re-identifications / false targets / re-acquisition, and a replay on
TUD-Campus with the real models that gives the same figures twice."""
from pathlib import Path

import numpy as np
import pytest

from edge_app.eval.target_seq import (FrameOutcome, identities, loop_frames, lost_spells, read_seqinfo,
                                      read_visible_gt, score_identity, summarise)

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mot15"
PETS, TUD = DATA / "PETS09-S2L1", DATA / "TUD-Campus"


def test_a_5hz_loop_takes_five_of_every_seven_frames_at_7fps_and_every_fifth_at_25fps():
    f = loop_frames(795, 7.0, 5.0)
    assert f[:9] == [0, 1, 2, 4, 5, 7, 8, 9, 11] and len(f) == 568
    assert loop_frames(71, 25.0, 5.0) == list(range(0, 71, 5))
    assert loop_frames(10, 2.0, 5.0) == list(range(10))      # slower source: each frame once


@pytest.mark.shared_data("mot15")
def test_visible_gt_drops_zero_marked_rows_and_seqinfo_gives_the_clock():
    raw = np.loadtxt(PETS / "gt" / "gt.txt", delimiter=",")
    gt = read_visible_gt(PETS)
    assert sum(len(v) for v in gt.values()) == int((raw[:, 6] != 0).sum()) < len(raw)
    assert read_seqinfo(PETS).fps == 7.0 and read_seqinfo(TUD).fps == 25.0
    row = raw[raw[:, 6] != 0][0]
    box = gt[int(row[0])][int(row[1])]
    assert np.allclose(box, [row[2], row[3], row[2] + row[4], row[3] + row[5]])
    assert identities(gt, [], 50) == sorted(i for i in np.unique(raw[raw[:, 6] != 0, 1]).astype(int)
                                            if ((raw[:, 1] == i) & (raw[:, 6] != 0)).sum() >= 50)


def test_bad_seqinfo_names_the_field(tmp_path):
    (tmp_path / "seqinfo.ini").write_text("[Sequence]\nname=x\nseqLength=3\n")
    with pytest.raises(ValueError, match="seqinfo.ini.*frameRate"):
        read_seqinfo(tmp_path)


def _o(frame, state, tid, tracks, dets=None, reid=False, score=None):
    return FrameOutcome(frame=frame, t=frame / 5.0, state=state, target_id=tid, score=score,
                        tracks={k: np.array(v, float) for k, v in tracks.items()},
                        detections=[np.array(d, float) for d in (dets if dets is not None else tracks.values())],
                        reidentified=reid)


def test_scoring_counts_wrong_reids_false_targets_and_reacquisition():
    a, b = [0, 0, 50, 100], [300, 0, 350, 100]
    gt = {}
    for f in range(20):
        gt[f + 1] = {2: np.array(b, float)}
        if f < 5 or f >= 12:
            gt[f + 1][1] = np.array(a, float)
    out = [_o(f, "tracking", 7, {7: a, 8: b}) for f in range(5)]
    out += [_o(5, "lost", None, {8: b})]
    out += [_o(6, "reidentified", 8, {8: b}, reid=True, score=0.97)]          # person 2: wrong
    out += [_o(f, "reidentified", 8, {8: b}) for f in range(7, 12)]          # a target while 1 is away
    out += [_o(12, "reidentified", 8, {8: b, 9: a})]                          # 1 back, not followed
    out += [_o(13, "lost", None, {9: a}, dets=[])]                            # 1 not detected
    out += [_o(14, "reidentified", 9, {9: a}, reid=True, score=0.9)]          # right
    out += [_o(f, "tracking", 9, {9: a}) for f in range(15, 20)]
    fig = score_identity(1, out, gt)
    assert fig["visible_frames"] == 13 and fig["detected_frames"] == 12
    assert fig["success_rate"] == pytest.approx(11 / 13) and fig["reid_success_rate"] == pytest.approx(11 / 12)
    assert [(r["frame"], r["picked"], r["correct"]) for r in fig["reidentifications"]] == [(7, 2, False), (15, 1, True)]
    assert fig["wrong_reidentifications"] == 1 and fig["correct_reidentifications"] == 1
    assert fig["false_target_frames"] == 6                                   # frames 6-11 (0-based)
    assert fig["returns"] == [{"t": 2.4, "frame": 13, "absent_s": 1.6, "reacquired_s": 0.4}]
    assert (fig["lost_spells"], fig["flickers"]) == (2, 2)                   # lost at 5 and 13, back next frame
    s = summarise([fig])
    assert s["wrong_reidentifications"] == 1 and s["median_reacquire_s"] == 0.4
    assert (s["lost_spells"], s["flickers"]) == (2, 2)


def test_a_lost_spell_is_a_flicker_only_when_a_target_is_back_within_the_window():
    st = ["tracking", "lost", "tracking", "lost", "lost", "lost", "lost", "lost", "lost", "reidentified", "lost"]
    out = [_o(f, s, None, {}) for f, s in enumerate(st)]               # 0.2 s per frame
    assert lost_spells(out) == (3, 1)               # 1-2: back after 0.2 s; 3-9: 1.2 s; 10: never back
    assert lost_spells(out, flicker_s=1.2) == (3, 2)


@pytest.mark.shared_data("mot15")
def test_replay_on_tud_campus_gives_the_same_figures_twice(models_dir, tmp_path):
    from edge_app.config import load_config
    from edge_app.runtime.target_eval import eval_target_seq

    cfg = load_config(None, {"export": {"models_dir": str(models_dir)}, "tracking": {"tracker": "appearance"}})
    one = eval_target_seq(str(TUD), cfg, min_frames=50, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("TUD-Campus-*.npz"))) == 1
    two = eval_target_seq(str(TUD), cfg, min_frames=50, cache_dir=tmp_path)
    assert one == two
    assert one["loop_frames"] == 15 and one["identities"] == len(one["per_identity"]) >= 2
    for p in one["per_identity"]:
        assert p["selected_gt_frame"] is not None and p["visible_frames"] > 0
        assert 0.0 <= p["success_rate"] <= 1.0 and len(p["timeline"]) >= p["visible_frames"]


def _perceived(frames: int, people: dict, emb: dict) -> list:
    """Synthetic loop-frame perception: ``people[frame] = [(key, box), ...]``; descriptors
    ``emb[key]`` and flat 8-channel feature maps (the replay's cache format)."""
    out = []
    for f in range(frames):
        rows = people.get(f, [])
        boxes = np.array([b for _, b in rows], np.float32).reshape(-1, 4)
        n = len(rows)
        kp = np.zeros((n, 17, 3), np.float32)
        out.append({"frame": f, "shape": (480, 640, 3), "boxes": boxes, "scores": np.full(n, 0.9, np.float32),
                    "keypoints": kp, "embeddings": np.array([emb[k] for k, _ in rows], np.float32).reshape(n, -1),
                    "maps": np.stack([np.full((8, 4, 2), 1.0 + i, np.float32) for i in range(n)])
                    if n else np.zeros((0, 8, 4, 2), np.float32)})
    return out


def test_a_person_is_selected_on_its_own_track_not_on_one_it_shares_with_someone_beside_it():
    """Two people walking together (gt 1 close beside gt 2): while only gt 2 is detected its
    track overlaps both gt boxes at IoU >= 0.5; gt 1 must not be selected on it (it would be
    followed as gt 2 and its own track excluded), but on its own track once it has one."""
    from edge_app.config import load_config
    from edge_app.runtime.target_replay import replay_identity

    a, b = [100, 100, 150, 250], [108, 100, 158, 250]          # IoU(a, b) = 0.72
    gt, people = {}, {}
    for f in range(30):
        gt[f + 1] = {1: np.array(a, float), 2: np.array(b, float)}
        people[f] = [("b", b)] + ([("a", a)] if f >= 8 else [])
    rng = np.random.default_rng(0)
    emb = {k: (v := rng.normal(size=16)) / np.linalg.norm(v) for k in "ab"}
    cfg = load_config(None, {"tracking": {"tracker": "appearance"}})
    outcomes, extra = replay_identity(_perceived(30, people, emb), gt, 1, 5.0, cfg)
    _, extra2 = replay_identity(_perceived(30, people, emb), gt, 2, 5.0, cfg)
    assert extra["selected_gt_frame"] > 9                        # not before gt 1 has its own track
    assert extra["selected_track"] != extra2["selected_track"]
    fig = score_identity(1, outcomes, gt, start_frame=extra["selected_gt_frame"])
    assert fig["wrong_reidentifications"] == 0 and fig["reid_success_rate"] == 1.0


def test_each_missed_frame_is_given_its_cause():
    a, b = [0, 0, 50, 100], [300, 0, 350, 100]
    gt = {f + 1: {1: np.array(a, float), 2: np.array(b, float)} for f in range(8)}
    out = [_o(0, "tracking", 7, {7: a, 8: b}),
           _o(1, "tracking", 7, {8: b}, dets=[a, b]),                 # own track missed: waits
           _o(2, "lost", None, {8: b}, dets=[a, b]),                  # detected, no track on it yet
           _o(3, "lost", None, {9: a, 8: b}),                         # a track on it, not re-identified
           _o(4, "reidentified", 8, {9: a, 8: b}, reid=True),         # someone else
           _o(5, "lost", None, {8: a}),                               # its track is an excluded one
           _o(6, "lost", None, {8: b}, dets=[b]),                     # not detected: not a loss
           _o(7, "tracking", 7, {7: a})]
    out[5].excluded = frozenset({8})
    fig = score_identity(1, out, gt)
    assert fig["losses"] == {"wrong_track": 1, "coasting": 1, "no_track": 1, "excluded": 1, "lost": 1}
    assert sum(fig["losses"].values()) == fig["detected_frames"] - round(fig["reid_success_rate"] * fig["detected_frames"])
    assert summarise([fig, fig])["losses"]["lost"] == 2


def test_a_track_that_was_someone_elses_is_not_selected_when_it_covers_the_person():
    """gt 3 steps out in front of gt 4, whose track 53 then covers gt 3 best (PETS09-S2L1,
    frame 530); selecting gt 3 waits for a track of its own."""
    from edge_app.eval.target_seq import selection_track
    from edge_app.types import Track

    g3, g4 = np.array([364, 412, 435, 562.]), np.array([385, 389, 443, 531.])
    t53 = Track(53, np.array([366, 410, 433, 560.]), 0.9, det_index=0)
    assert selection_track({3: g3, 4: g4}, 3, [t53], {53: 4}) is None
    assert selection_track({3: g3, 4: g4}, 3, [t53], {53: 3}) == 53
    assert selection_track({3: g3, 4: g4}, 4, [t53], {53: 4}) is None      # one-to-one: 53 is gt 3's here
    t58 = Track(58, np.array([317, 400, 379, 548.]), 0.9, det_index=1)
    assert selection_track({3: np.array([317, 400, 379, 548.])}, 3, [t53, t58], {53: 4, 58: 3}) == 58


def test_the_perception_cache_key_ignores_thread_counts_and_not_the_detector_setting(tmp_path):
    from dataclasses import replace
    from types import SimpleNamespace

    from edge_app.config import load_config
    from edge_app.runtime.target_eval import _cache_key

    video = tmp_path / "v.avi"
    video.write_bytes(b"x")
    stages = SimpleNamespace(detector=SimpleNamespace(entry=SimpleNamespace(sha256="a")),
                             embedder=SimpleNamespace(entry=SimpleNamespace(sha256="b")))
    cfg = load_config(None)
    key = _cache_key(cfg, stages, video, [0, 1])
    threads = replace(cfg, detector=replace(cfg.detector, intra_op_threads=1),
                      embedder=replace(cfg.embedder, intra_op_threads=3))
    assert _cache_key(threads, stages, video, [0, 1]) == key
    assert _cache_key(replace(cfg, detector=replace(cfg.detector, imgsz=960)), stages, video, [0, 1]) != key


def test_a_reidentification_onto_a_partly_hidden_box_is_judged_by_the_person_its_track_then_matches():
    a, b = [0, 0, 50, 100], [300, 0, 350, 100]
    partial = [0, 55, 50, 100]                                   # IoU 0.45 with a: matches nobody
    gt = {f + 1: {1: np.array(a, float), 2: np.array(b, float)} for f in range(6)}
    out = [_o(0, "tracking", 7, {7: a, 8: b}), _o(1, "lost", None, {8: b}, dets=[b]),
           _o(2, "reidentified", 9, {9: partial, 8: b}, reid=True), _o(3, "reidentified", 9, {9: a, 8: b})]
    fig = score_identity(1, out, gt)
    assert [(r["frame"], r["picked"], r["correct"], r.get("judged_frame")) for r in fig["reidentifications"]] \
        == [(3, 1, True, 4)]
    wrong = out[:3] + [_o(3, "reidentified", 9, {9: b, 8: a})]   # the track then sits on person 2
    assert score_identity(1, wrong, gt)["wrong_reidentifications"] == 1


def test_a_replay_on_the_sequences_tracks_run_once_gives_what_the_tracker_inside_it_gives():
    """bench/target.py tracks a sequence once for every identity and setting where the tracks
    do not depend on the target (the target's birth hint off; with it on, shared tracks are
    refused: tests/test_birth_hint.py), so each identity's outcomes must be those of its own
    tracker run; a track list of another length is refused."""
    from edge_app.config import load_config
    from edge_app.runtime.target_replay import replay_identity, track_sequence

    a, b = [100, 100, 150, 250], [400, 100, 450, 250]
    gt, people = {}, {}
    for f in range(40):
        dx = 4 * f
        boxes = {1: [a[0] + dx, a[1], a[2] + dx, a[3]], 2: [b[0] - dx, b[1], b[2] - dx, b[3]]}
        gt[f + 1] = {k: np.array(v, float) for k, v in boxes.items()}
        people[f] = [(k, boxes[k]) for k in (1, 2) if not (k == 1 and 15 <= f < 22)]   # gt 1 hidden 7 frames
    rng = np.random.default_rng(1)
    emb = {k: (v := rng.normal(size=16)) / np.linalg.norm(v) for k in (1, 2)}
    cfg = load_config(None, {"tracking": {"tracker": "appearance"}, "reid": {"target": {"birth_hint": False}}})
    perceived = _perceived(40, people, emb)
    tracked = track_sequence(perceived, 5.0, cfg)
    for pid in (1, 2):
        own, extra = replay_identity(perceived, gt, pid, 5.0, cfg)
        given, extra2 = replay_identity(perceived, gt, pid, 5.0, cfg, tracked=tracked)
        assert [(o.state, o.target_id, sorted(o.tracks)) for o in own] == \
            [(o.state, o.target_id, sorted(o.tracks)) for o in given]
        assert any(o.target_id is not None for o in own) and extra == extra2
    with pytest.raises(ValueError, match="tracked has 39 frames"):
        replay_identity(perceived, gt, 1, 5.0, cfg, tracked=tracked[:-1])
