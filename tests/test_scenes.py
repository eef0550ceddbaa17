"""Benchmark scenes: renderer geometry, occlusion order, determinism, ground truth, scoring."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from edge_app.cli_scenes import load_or_build_bank, make_scene_files, save_bank
from edge_app.eval import scenes as sc
from edge_app.eval.scenes_settings import ScenesSettings
from edge_app.eval.sim import CameraPose
from edge_app.eval import sprites as sprites_mod
from edge_app.eval.sprites import CROWD, Sprite, SpriteBank, ccf_sprites, cut_sprite, keypoints_plausible
from edge_app.tracking.mot_io import read_mot

SMALL = dict(image_width=320, image_height=240, focal_px=230.0, window_frames=30, min_target_s=4.0,
             first_crossing_s=1.0, background_still="floor", background_following="floor")


@pytest.fixture(scope="module")
def small_settings():
    return ScenesSettings(**SMALL)


@pytest.fixture(scope="module")
def bank(shared_data, small_settings):
    """A bank from the ccf crops only (no detector needed); a plain 'crowd' identity made of the
    ccf look-alikes so everyone gets a sprite."""
    b = SpriteBank()
    ccf_sprites(str(shared_data / "reid" / "ccf"), small_settings, b)
    b.add("crowd-ccf", CROWD, b.identities["ccf-neg-01"][:4])
    return b


def _solid_sprite(h=100, w=40, colour=(0, 0, 255)):
    return Sprite(np.full((h, w, 3), colour, np.uint8), np.full((h, w), 255, np.uint8), "test")


def _level_pose(s):
    return CameraPose(0.0, 0.0, s.camera_height_m, 0.0, 0.0)  # at the origin looking along +x


# --------------------------------------------------------------------------- geometry

@pytest.mark.parametrize("d", [2.0, 4.0, 8.0])
def test_person_at_distance_d_has_expected_pixel_height(d):
    s = ScenesSettings()
    p = sc.place_person(1, (d, 0.0), _level_pose(s), _solid_sprite(), s)
    x1, y1, x2, y2 = p.rect
    assert abs((y2 - y1) - s.focal_px * s.person_height_m / d) <= 1.0
    # Feet on the projected ground point, head at 1.7 m, centred (the person is straight ahead).
    assert abs(y2 - (s.image_height / 2 + s.focal_px * s.camera_height_m / d)) <= 1.0
    assert abs((x1 + x2) / 2 - s.image_width / 2) <= 1.0
    assert abs((x2 - x1) - (y2 - y1) * 40 / 100) <= 1.0   # the sprite keeps its aspect ratio
    assert p.depth == pytest.approx(d)


def test_default_camera_sees_the_whole_followed_person():
    """The following camera (1.4 m behind the target) must see it from head to feet: the
    default pitch is the framing pitch of the default geometry, and the box is inside the image."""
    s = ScenesSettings()
    assert s.pitch_deg == pytest.approx(sc.framing_pitch_deg(s.camera_height_m, s.person_height_m,
                                                             s.follow_distance_m), abs=0.01)
    pose = CameraPose(0.0, 0.0, s.camera_height_m, 0.0, np.radians(s.pitch_deg))
    x1, y1, x2, y2 = sc.place_person(1, (s.follow_distance_m, 0.0), pose, _solid_sprite(), s).rect
    assert 0 < y1 and y2 < s.image_height
    assert (y1 + y2) / 2 == pytest.approx(s.image_height / 2, abs=0.02 * s.image_height)  # centred
    # The old camera (f = 460, 55 deg vertical FOV) cannot: the person spans more than its FOV.
    old = ScenesSettings(focal_px=460.0)
    span = np.degrees(np.arctan2(s.camera_height_m, s.follow_distance_m)
                      + np.arctan2(s.person_height_m - s.camera_height_m, s.follow_distance_m))
    assert span > 2 * np.degrees(np.arctan2(old.image_height / 2, old.focal_px))


def test_person_to_the_left_is_left_and_behind_camera_is_dropped():
    s = ScenesSettings()
    left = sc.place_person(1, (4.0, 1.0), _level_pose(s), _solid_sprite(), s)  # +y is left of +x
    assert (left.rect[0] + left.rect[2]) / 2 == pytest.approx(s.image_width / 2 - s.focal_px * 1.0 / 4.0, abs=1.0)
    assert sc.place_person(2, (-3.0, 0.0), _level_pose(s), _solid_sprite(), s) is None


def test_nearer_person_occludes_farther_whatever_the_input_order():
    s = ScenesSettings(image_width=320, image_height=240, focal_px=230.0)
    pose = _level_pose(s)
    near = sc.place_person(1, (3.0, 0.0), pose, _solid_sprite(colour=(0, 0, 255)), s)
    far = sc.place_person(2, (6.0, 0.1), pose, _solid_sprite(colour=(255, 0, 0)), s)
    bg = np.zeros((240, 320, 3), np.uint8)
    bgd = np.full((240, 320), np.nan, np.float32)
    a = sc.render(bg, bgd, [far, near], s)
    b = sc.render(bg, bgd, [near, far], s)
    assert np.array_equal(a.bgr, b.bgr)
    cy, cx = 120 + 20, 160
    assert tuple(a.bgr[cy, cx]) == (0, 0, 255)          # the near (red) one is on top
    assert a.depth[cy, cx] == pytest.approx(near.depth)
    vis = dict(zip([p.pid for p in a.placed], a.visible))
    assert vis[1] == pytest.approx(1.0, abs=0.01)
    assert vis[2] < 0.5                                  # hidden behind the near one
    gt_ids = [pid for pid, _ in sc.ground_truth(a, s)]
    assert gt_ids == [1]


def test_gt_box_is_the_rendered_sprite_extent(bank):
    s = ScenesSettings(image_width=320, image_height=240, focal_px=230.0)
    pose = _level_pose(s)
    spr = bank.identities["ccf-target"][0]
    people = [sc.place_person(7, (4.0, 0.8), pose, spr, s), sc.place_person(9, (5.0, -1.2), pose, spr, s)]
    r = sc.render(np.zeros((240, 320, 3), np.uint8), np.full((240, 320), np.nan, np.float32), people, s)
    for i, (pid, box) in enumerate(sc.ground_truth(r, s)):
        ys, xs = np.nonzero(r.labels == i)
        # The sprite is cropped tight to its mask: its painted pixels span the box (1 px tolerance).
        assert abs(xs.min() - box[0]) <= 1 and abs(xs.max() + 1 - box[2]) <= 1
        assert abs(ys.min() - box[1]) <= 1 and abs(ys.max() + 1 - box[3]) <= 1


def _legs_like_the_ground(h=128, w=44):
    """A whole-person crop whose lower legs have the ground's colour: GrabCut on colour alone
    drops them (as it did on ccf p13: 96 of 128 rows)."""
    rng = np.random.default_rng(0)
    img = np.clip(rng.normal(120, 6, (h, w, 3)), 0, 255).astype(np.uint8)   # grey street
    cv2.ellipse(img, (w // 2, 12), (7, 10), 0, 0, 360, (30, 30, 40), -1)     # head
    img[22:88, 8:w - 8] = (40, 60, 200)                                    # red coat
    return img


def test_whole_person_crop_keeps_its_full_height():
    s = ScenesSettings()
    img = _legs_like_the_ground()
    h, w = img.shape[:2]
    sp = cut_sprite(img, (0.0, 0.0, float(w), float(h)), None, s, "test")
    assert sp is not None
    assert sp.mask.shape[0] == h and sp.bgr.shape[:2] == sp.mask.shape      # not cut to the coat
    assert sp.mask[0].any() and sp.mask[-1].any()                           # head to feet painted
    assert sp.mask.shape[1] <= w and sp.mask[:, 0].any() and sp.mask[:, -1].any()  # width tight to it
    # Rendered at 4 m it is a whole 1.7 m person (not stretched) and its GT box is its painted extent.
    rs = ScenesSettings(image_width=320, image_height=240, focal_px=230.0)
    p = sc.place_person(1, (4.0, 0.0), _level_pose(rs), sp, rs)
    r = sc.render(np.zeros((240, 320, 3), np.uint8), np.full((240, 320), np.nan, np.float32), [p], rs)
    (_, box), = sc.ground_truth(r, rs)
    assert abs((box[3] - box[1]) - rs.focal_px * rs.person_height_m / 4.0) <= 1.0
    ys, xs = np.nonzero(r.labels == 0)
    assert abs(ys.min() - box[1]) <= 1 and abs(ys.max() + 1 - box[3]) <= 1
    assert abs(xs.min() - box[0]) <= 1 and abs(xs.max() + 1 - box[2]) <= 1
    # The coat's rows are painted as the coat: only the crop's own pixels are used.
    coat = (sp.mask[30:80] > 0)
    assert np.all(sp.bgr[30:80][coat][:, 2] > 150)


def test_ccf_sprites_span_their_crops(shared_data, bank):
    """Every ccf crop is a whole-person box: each sprite is as tall as its crop (128 rows)."""
    heights = [sp.mask.shape[0] for name in bank.of_kind("target") + bank.of_kind("look_alike")
               for sp in bank.identities[name]]
    assert len(heights) == len(list((shared_data / "reid" / "ccf").glob("*.jpg")))
    assert set(heights) == {128}
    assert all(sp.mask[-1].any() for sp in bank.identities["ccf-target"])


def test_bank_of_an_older_version_is_rebuilt(tmp_path, cfg):
    s = ScenesSettings()
    old = SpriteBank(sources=["ccf"])
    old.add("ccf-target", "target", [_solid_sprite(h=96)])
    save_bank(old, tmp_path)
    index = json.loads((tmp_path / "index.json").read_text())
    index["version"] = sprites_mod.BANK_VERSION - 1
    (tmp_path / "index.json").write_text(json.dumps(index))
    built = []

    def fake_build(cfg_, s_, assets):
        built.append(assets.ccf_dir)
        b = SpriteBank(sources=["ccf"])
        b.add("ccf-target", "target", [_solid_sprite(h=128)])
        return b

    bank = load_or_build_bank(cfg, s, lambda: sprites_mod.BankAssets("ccf-dir", "models"),
                              folder=tmp_path, build=fake_build)
    assert built == ["ccf-dir"] and bank.identities["ccf-target"][0].mask.shape[0] == 128
    assert sprites_mod.bank_version(tmp_path) == sprites_mod.BANK_VERSION
    # Same version: loaded from the cache, not rebuilt.
    load_or_build_bank(cfg, s, lambda: sprites_mod.BankAssets("ccf-dir", "models"),
                       folder=tmp_path, build=fake_build)
    assert built == ["ccf-dir"]


def test_floor_depth_matches_ground_geometry():
    s = ScenesSettings(image_width=320, image_height=240, focal_px=230.0)
    img, depth = sc.floor_background(_level_pose(s), s)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    row = 200  # below the horizon: depth = f * camera height / (v - cy)
    v = row + 0.5 - 120
    assert depth[row, 160] == pytest.approx(s.focal_px * s.camera_height_m / v, rel=1e-4)
    assert np.all(np.isnan(depth[:120]))                  # above the horizon: no reading


def test_target_walking_out_of_depth_range_ends_the_window(cfg):
    """A target walking straight away from a still camera leaves the view at max_depth_m
    (no 3-D position beyond it); the window ends there, with no tail of far frames."""
    import dataclasses

    s = ScenesSettings(first_crossing_s=1.0, min_target_s=2.0, target_crossings=0)
    times = np.arange(0.0, 12.0, 1.0 / s.render_hz)
    walk = sc.Trajectory(1, np.array([0.0, 12.0]), np.array([[3.0, 0.0], [3.0 + 12.0 * 1.0, 0.0]]))  # 1 m/s
    pose = _level_pose(s)
    plan = sc.Plan(1, 0.0, times, [pose] * len(times), {1: walk}, [], 1)
    sim = dataclasses.replace(cfg.eval.sim, image_width=s.image_width, image_height=s.image_height)
    inside, _ = sc.target_visibility(plan, s, sim)
    depth = 3.0 + times
    np.testing.assert_array_equal(inside, depth <= s.max_depth_m)
    done, _ = sc.finish_plan(plan, s, np.random.default_rng(0), sim)
    assert len(done.times) == int(np.count_nonzero(depth <= s.max_depth_m))


def _pose_motion(poses, hz):
    xy = np.array([[p.x, p.y] for p in poses])
    yaw = np.unwrap([p.yaw for p in poses])
    speed = np.hypot(*np.diff(xy, axis=0).T) * hz
    return xy, speed, np.degrees(np.abs(np.diff(yaw))) * hz


def test_following_robot_keeps_its_distance_within_a_mobile_base_limits():
    s = ScenesSettings()
    hz = s.render_hz
    times = np.arange(0, 20, 1 / hz)
    # Walks east at 1.3 m/s for 8 s, turns a right angle, walks north.
    corner = np.array([10.4, 0.0])
    tr = sc.Trajectory(1, np.array([0.0, 8.0, 20.0]), np.array([[0.0, 0.0], corner, corner + [0, 15.6]]))
    poses = sc.following_poses(tr, times, np.array([1.0, 0.0]), s)
    xy, speed, yaw_rate = _pose_motion(poses, hz)
    assert speed.max() <= s.follow_max_speed_mps + 1e-6
    assert np.abs(np.diff(speed)).max() * hz <= s.follow_max_accel_mps2 + 1e-6
    assert yaw_rate.max() <= s.follow_max_yaw_rate_dps + 1e-6
    dist = np.array([np.hypot(*(tr.at(t) - p)) for t, p in zip(times, xy)])
    assert dist[:35] == pytest.approx(s.follow_distance_m, abs=0.05)   # straight: at the follow distance
    assert dist.max() < s.follow_distance_m + 1.0                      # the corner: it falls behind, not lost
    assert dist[-10:] == pytest.approx(s.follow_distance_m, abs=0.1)   # and catches up
    for t, p in zip(times[-10:], poses[-10:]):                          # facing the target
        to = tr.at(t) - [p.x, p.y]
        assert abs(np.degrees(np.arctan2(to[1], to[0]) - p.yaw)) < 3.0


def test_following_robot_backs_off_a_target_coming_closer():
    s = ScenesSettings()
    times = np.arange(0, 8, 1 / s.render_hz)
    # Stands 3 s, then walks 2.4 m back towards the robot (0.8 m/s), then stands.
    tr = sc.Trajectory(1, np.array([0.0, 3.0, 6.0, 8.0]), np.array([[5.0, 0.0], [5.0, 0.0], [2.6, 0.0], [2.6, 0.0]]))
    poses = sc.following_poses(tr, times, np.array([1.0, 0.0]), s)
    dist = np.array([np.hypot(*(tr.at(t) - [p.x, p.y])) for t, p in zip(times, poses)])
    assert dist.min() > s.follow_distance_m - 0.3                     # never closer than ~1.1 m
    assert dist[-3:] == pytest.approx(s.follow_distance_m, abs=0.1)


def test_following_robot_does_not_circle_a_target_shuffling_in_place():
    """A standing target that steps 0.3 m this way and that (as ETH's annotations do) must not
    send the robot round it: it stays put and turns a little to face it."""
    s = ScenesSettings()
    rng = np.random.default_rng(0)
    t = np.arange(0, 16.4, 0.4)
    xy = np.array([5.0, 0.0]) + rng.normal(0, 0.15, (len(t), 2))
    tr = sc.Trajectory(1, t, xy)
    times = np.arange(0, 16, 1 / s.render_hz)
    poses = sc.following_poses(tr, times, np.array([1.0, 0.0]), s)
    xy_cam, speed, yaw_rate = _pose_motion(poses, s.render_hz)
    assert yaw_rate.max() <= s.follow_max_yaw_rate_dps + 1e-6
    assert np.hypot(*(xy_cam - xy_cam[0]).T).max() < 0.6
    around = np.degrees(np.arctan2(xy_cam[:, 1], xy_cam[:, 0] - 5.0))     # where it stands round the spot
    assert np.ptp(np.unwrap(around, period=360)) < 10.0


def test_keypoint_plausibility():
    s = ScenesSettings(bank_min_keypoints=4)
    kp = np.zeros((17, 3), np.float32)
    for i, y in ((0, 10), (5, 30), (6, 30), (11, 60), (12, 60), (15, 100), (16, 100)):
        kp[i] = (50, y, 0.9)
    assert keypoints_plausible(kp, s)
    upside_down = kp.copy()
    upside_down[:, 1] = 110 - upside_down[:, 1]
    assert not keypoints_plausible(upside_down, s)


# --------------------------------------------------------------------------- made scenes

def _digest(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def made(tmp_path_factory, shared_data, cfg, bank, small_settings):
    root = tmp_path_factory.mktemp("scenes")
    src = str(shared_data / "groups" / "zara01")
    infos = {}
    for name, seed, camera in (("a", 3, "following"), ("b", 3, "following"), ("c", 4, "following"),
                               ("s", 3, "still")):
        infos[name] = make_scene_files(src, camera, seed, str(root / name), cfg, bank=bank,
                                       settings=small_settings)
    return root, infos


def test_same_seed_same_bytes_other_seed_differs(made):
    root, infos = made
    a, b, c = _digest(root / "a"), _digest(root / "b"), _digest(root / "c")
    assert set(a) == {"scene.mcap", "scene.json", "gt/persons.txt", "gt/groups.json", "gt/target.txt"}
    assert a == b
    assert a != c


def test_ground_truth_is_consistent(made, small_settings):
    root, infos = made
    for name in ("a", "s"):
        d, info = root / name, infos[name]
        s = small_settings
        n = info["window"]["frames"]
        gt = read_mot(str(d / "gt" / "persons.txt"))
        assert gt.frames.min() >= 1 and gt.frames.max() <= n
        x1, y1 = gt.tlwh[:, 0], gt.tlwh[:, 1]
        assert np.all(x1 >= 0) and np.all(y1 >= 0)
        assert np.all(x1 + gt.tlwh[:, 2] <= s.image_width + 1e-6)
        assert np.all(y1 + gt.tlwh[:, 3] <= s.image_height + 1e-6)
        assert np.all(gt.tlwh[:, 3] >= s.min_box_height_px)
        for f in range(1, n + 1):  # one row per person and frame
            ids = gt.ids[gt.rows_of(f)]
            assert len(ids) == len(set(ids.tolist()))
        groups = sc.read_gt_groups(str(d))
        assert sorted(groups) == list(range(1, n + 1))
        for f, gs in groups.items():
            present = set(gt.ids[gt.rows_of(f)].tolist())
            for _, members in gs:
                assert len(members) >= 2 and set(members) <= present
        target = sc.read_gt_target(str(d))
        assert sorted(target) == list(range(1, n + 1))
        tid = info["target_id"]
        seen = 0
        for f, box in target.items():
            rows = gt.rows_of(f)
            mine = rows[gt.ids[rows] == tid]
            if box is None:
                assert len(mine) == 0
                continue
            seen += 1
            assert len(mine) == 1
            t = gt.tlwh[mine[0]]
            np.testing.assert_allclose(box, [t[0], t[1], t[0] + t[2], t[1] + t[3]], atol=0.011)
        assert target[1] is not None                       # the target is there at the start
        assert seen >= 0.5 * n
        assert info["sprites"][str(tid)] == "ccf-target"
        assert info["target_occlusions"] >= 2               # it crosses behind distractors twice
        assert len(info["crossers"]) == s.target_crossings
        assert all(info["sprites"][str(c["id"])].startswith("ccf-neg") for c in info["crossers"])


def test_recording_replays_with_depth_and_intrinsics(made, cfg, small_settings):
    from edge_app.sources import open_source

    root, infos = made
    src = open_source(str(root / "a" / "scene.mcap"), cfg.source)
    frames = []
    while (f := src.read()) is not None:
        frames.append(f)
    src.close()
    assert [f.index for f in frames] == list(range(infos["a"]["window"]["frames"]))
    f0 = frames[0]
    assert f0.bgr.shape == (240, 320, 3) and f0.depth.shape == (240, 320)
    assert f0.intrinsics.fx == small_settings.focal_px
    # The target stands 1.4 m ahead of the following camera: its depth at the image centre.
    tgt = sc.read_gt_target(str(root / "a"))[1]
    cx, cy = int((tgt[0] + tgt[2]) / 2), int((tgt[1] + tgt[3]) / 2)
    assert f0.depth[cy - 2:cy + 3, cx - 2:cx + 3].mean() == pytest.approx(small_settings.follow_distance_m, abs=0.15)


def test_bad_camera_and_bad_gt_rows_are_named(tmp_path, shared_data, cfg, bank, small_settings):
    with pytest.raises(ValueError, match="camera"):
        sc.make_scene(str(shared_data / "groups" / "eth"), "drone", 0, cfg, bank=bank, settings=small_settings)
    (tmp_path / "gt").mkdir()
    (tmp_path / "gt" / "target.txt").write_text("1,2,3,4,5\n2,1,2\n")
    with pytest.raises(ValueError, match=r"target\.txt:2"):
        sc.read_gt_target(str(tmp_path))


# --------------------------------------------------------------------------- scoring

def _oracle_jsonl(scene_dir: Path, path: Path, wrong_target_frames=()):
    """frames.jsonl reporting exactly the ground truth (ids = true ids)."""
    info = json.loads((scene_dir / "scene.json").read_text())
    gt = read_mot(str(scene_dir / "gt" / "persons.txt"))
    groups = sc.read_gt_groups(str(scene_dir))
    with open(path, "w") as fh:
        for k in range(info["window"]["frames"]):
            f = k + 1
            rows = gt.rows_of(f)
            persons = [{"id": int(gt.ids[r]), "box": [float(gt.tlwh[r, 0]), float(gt.tlwh[r, 1]),
                        float(gt.tlwh[r, 0] + gt.tlwh[r, 2]), float(gt.tlwh[r, 1] + gt.tlwh[r, 3])],
                        "score": 1.0} for r in rows]
            ids = {p["id"] for p in persons}
            tid = info["target_id"] if info["target_id"] in ids else None
            if f in wrong_target_frames:
                tid = next((i for i in sorted(ids) if i != info["target_id"]), None)
            fh.write(json.dumps({"frame": k, "persons": persons, "target": {"id": tid},
                                 "groups": [{"id": gi, "members": m} for gi, m in groups.get(f, [])]}) + "\n")


def test_scoring_of_a_perfect_run_and_of_a_wrong_target(made, cfg, tmp_path):
    root, infos = made
    d = root / "s"
    _oracle_jsonl(d, tmp_path / "perfect.jsonl")
    fig = sc.eval_scene(str(d), cfg, frames_jsonl=str(tmp_path / "perfect.jsonl"))
    assert fig["idf1"] == pytest.approx(1.0) and fig["mota"] == pytest.approx(1.0)
    assert fig["target_success_rate"] == pytest.approx(1.0)
    assert fig["target_losses"] == 0
    if fig["groups"]["true_groups"]:
        assert fig["group_f1_23"] == pytest.approx(1.0)
    target = sc.read_gt_target(str(d))
    visible = [f for f, b in target.items() if b is not None]
    wrong = set(visible[2:5])  # three frames reported on someone else (when someone else is there)
    gt = read_mot(str(d / "gt" / "persons.txt"))
    wrong = {f for f in wrong if len(gt.rows_of(f)) >= 2}
    _oracle_jsonl(d, tmp_path / "wrong.jsonl", wrong_target_frames=wrong)
    fig2 = sc.eval_scene(str(d), cfg, frames_jsonl=str(tmp_path / "wrong.jsonl"))
    # A wrong person is a failure when its centre is further than 50 px from the target's.
    tid = infos["s"]["target_id"]
    expected_fails = 0
    for f in wrong:
        rows = gt.rows_of(f)
        other = next(r for r in rows[np.argsort(gt.ids[rows])] if gt.ids[r] != tid)
        centre = lambda b: np.array([b[0] + b[2] / 2, b[1] + b[3] / 2])  # noqa: E731
        t = target[f]
        expected_fails += int(np.hypot(*(centre(gt.tlwh[other]) - (t[:2] + t[2:]) / 2)) > 50.0)
    assert wrong and fig2["target_frames"] == len(visible)
    assert len(visible) - fig2["target_successes"] == expected_fails
    assert fig2["target_success_rate"] == pytest.approx(1.0 - expected_fails / len(visible))
    table = sc.format_scene_table([fig, fig2])
    assert "IDF1" in table and table.count("\n") == 2


def test_score_target_counts_losses_recoveries_and_delay():
    box = np.array([100.0, 100.0, 140.0, 200.0])
    gt = {1: box, 2: box, 3: None, 4: None, 5: box, 6: box, 7: box, 8: box}
    far = box + 200.0
    pred = {1: box, 2: box, 3: None, 4: None, 5: far, 6: far, 7: box, 8: box + 10.0}
    fig = sc.score_target(gt, pred, 50.0, 5.0)
    assert fig["target_frames"] == 6 and fig["target_successes"] == 4
    assert fig["target_success_rate"] == pytest.approx(4 / 6)
    assert fig["target_losses"] == 1 and fig["target_recoveries"] == 1
    assert fig["reid_delay_s_mean"] == pytest.approx(2 / 5.0)  # found 2 frames after it reappeared


def test_recorded_robot_pose_and_camera_mount_give_the_scene_camera(made, cfg):
    """Each frame carries T_map_robot and scene.json the camera mount: together they are the
    renderer's camera (a world point seen in the camera frame maps back to itself), and the
    scene's run config hands the mount to the target's map geometry."""
    import math

    from edge_app.reid.geometry import camera_to_robot, invert, pose_from_message, transform_points
    from edge_app.reid.settings import TransformSettings
    from edge_app.sources import open_source

    root, infos = made
    info = infos["a"]
    mount = info["camera_mount"]
    t_robot_camera = camera_to_robot(TransformSettings(**mount))
    src = open_source(str(root / "a" / "scene.mcap"), cfg.source)
    frames = []
    while (f := src.read()) is not None:
        frames.append(f)
    src.close()
    assert all(f.robot_pose is not None for f in frames)
    pitch = math.radians(-90.0 - mount["camera_rpy_deg"][0])
    world = np.array([[3.0, -1.0, 1.1], [0.5, 2.0, 0.2]])
    for f in frames[:: max(1, len(frames) // 5)]:
        p = f.robot_pose
        cam = CameraPose(p["x"], p["y"], mount["camera_translation"][2], p["yaw"], pitch)
        t_map_camera = pose_from_message(p) @ t_robot_camera
        np.testing.assert_allclose(transform_points(invert(t_map_camera), world), cam.world_to_camera(world),
                                   atol=1e-6)
    run = sc.eval_config(cfg, info, "depth_sort")
    assert run.reid.transform.camera_rpy_deg == mount["camera_rpy_deg"]
    assert run.runtime.pose.source == "frame"
