"""Benchmark scenes: real people composited along real ETH/UCY trajectories, seen by a robot camera.

``make_scene`` picks a target person and a time window in a scene of ``groups/``, places
the virtual camera of ``edge_app.eval.sim`` (still, or a robot following the target at 1.4 m),
dresses everyone in a sprite of the bank (``edge_app.eval.sprites``: the target wears the
ccf positives, the nearest people and the walkers that cross between camera and target wear
the ccf look-alikes, a group may share one style), and paints each frame far to near onto
a background (vtest.avi's empty plate or a floor cast from the camera pose), with synthetic
depth from the same geometry. ``edge_app.cli_scenes.write_scene`` writes it, in OUT (this
module writes nothing):

- ``scene.mcap``: colour (JPEG) + depth (16-bit PNG, mm) + intrinsics per frame (FrameRecorder);
- ``gt/persons.txt``: MOT15 rows ``frame,id,x,y,w,h,1,-1,-1,-1`` (1-based frames; people
  whose foreground is at least ``min_visible`` unoccluded and in the image; the box is the
  sprite's extent, clipped to the image);
- ``gt/groups.json``: per frame the true groups (>= 2 members) among those people;
- ``gt/target.txt``: ``frame,x,y,w,h`` when the target is in persons.txt, else ``frame,``;
- ``scene.json``: source, window, camera, seed, sprite of each person, crossings, intrinsics.
Seeded and deterministic: the same inputs and seed give the same bytes.

``eval_scene`` runs the real pipeline on ``scene.mcap`` (the target is selected as the
person nearest the image centre, which the scene guarantees at its first frames) and scores
``frames.jsonl``: person MOTA / IDF1 / HOTA (motmetrics, TrackEval), group F1 (T = 2/3, 1)
and group MOTA, the same group F1 with REGROUP on the exact boxes, and the target success
rate (centre within ``eval.target_success_px``), losses, recoveries and re-ID delays.
"""
from __future__ import annotations

import dataclasses
import math
import os
import zlib
from typing import Optional

import numpy as np

from edge_app.eval.compositor import (  # noqa: F401  (the parts, re-exported: scenes' public names)
    Placed, Rendered, camera_rays, floor_background, ground_depth, place_person, render, vtest_plate)
from edge_app.eval.io import (  # noqa: F401
    GT_GROUPS, GT_PERSONS, GT_TARGET, RECORDING, SCENE_FILE, VIDEO, read_frames_jsonl, read_gt_groups,
    read_gt_target, read_scene_json)
from edge_app.eval.scene_camera import (  # noqa: F401
    Trajectory, following_poses, framing_pitch_deg, intrinsics_of, still_pose, trajectories)
from edge_app.eval.scene_plan import (  # noqa: F401
    CROSSER_ID_BASE, MAX_TARGET_TRIES, Plan, assign_sprites, finish_plan, ground_truth, nearest_centre,
    plan_candidates, render_plan_frame, target_visibility)
from edge_app.eval.scene_scoring import IOU_MATCH, exact_box_groups, score_groups  # noqa: F401
from edge_app.eval.scenes_settings import ScenesSettings
from edge_app.eval.sim import CameraPose, load_scene
from edge_app.eval.sprites import SpriteBank
from edge_app.eval.target import score_target  # noqa: F401  (re-exported)
from edge_app.types import Frame

CAMERAS = ("still", "following")
SELECTION_FRAMES = 6       # the target must be nearest the image centre in this many first frames
                           # (SORT confirms a track after min_hits = 3 frames; the pipeline then selects)
SEEN_ENOUGH = 0.8          # a candidate target seen this share of the window is taken at once


def scenes_settings(cfg) -> ScenesSettings:
    return cfg.eval.scenes


# --------------------------------------------------------------------------- make_scene

def _rng(seed: int, scene: str, camera: str):
    return np.random.default_rng([int(seed), zlib.crc32(scene.encode()), CAMERAS.index(camera)])


def make_scene(from_dir: str, camera: str, seed: int, cfg, bank: SpriteBank,
               settings: Optional[ScenesSettings] = None, plate: Optional[np.ndarray] = None) -> "SceneRender":
    """Plan one benchmark scene (see the module doc); returns its :class:`SceneRender`, whose
    frames are rendered as they are read. Nothing is written here: ``edge_app.cli_scenes``
    writes the recording, the gt files and scene.json.

    ``bank``: the sprite bank (``cli_scenes.load_or_build_bank``); ``plate``: vtest.avi's
    empty plate (``cli_scenes.cached_vtest_plate``), needed when the camera's background is
    ``vtest``."""
    if camera not in CAMERAS:
        raise ValueError(f"camera: {camera!r} is not one of {list(CAMERAS)}")
    s = settings or scenes_settings(cfg)
    s.validate()
    scene = load_scene(from_dir)
    rng = _rng(seed, scene.name, camera)
    trajs = trajectories(scene, cfg.eval.sim.annotation_interval_s)
    background_kind = s.background_still if camera == "still" else s.background_following
    backdrop = _backdrop(s, camera, background_kind, plate)
    sim_settings = dataclasses.replace(cfg.eval.sim, image_width=s.image_width, image_height=s.image_height)
    plan, sprites = _choose_plan(scene, trajs, camera, s, rng, bank, backdrop, sim_settings)
    tgt_dist = float(np.hypot(*(plan.people[plan.target].at(plan.times[0])
                                - [plan.poses[0].x, plan.poses[0].y])))
    info = {
        "scene": scene.name, "camera": camera, "seed": int(seed), "background": background_kind,
        "window": {"first_annotated_frame": int(scene.frame_numbers[0] + round(plan.t0 / cfg.eval.sim.annotation_interval_s) * scene.step),
                   "t0_s": round(plan.t0, 3), "frames": len(plan.times), "render_hz": s.render_hz},
        "target_id": plan.target, "crossers": plan.crossers,
        "sprites": {str(pid): sprites[pid] for pid in sorted(sprites)},
        "bank_sources": bank.sources, "intrinsics": intrinsics_of(s).to_dict(),
        "camera_start": {"x": round(plan.poses[0].x, 3), "y": round(plan.poses[0].y, 3),
                         "yaw_deg": round(math.degrees(plan.poses[0].yaw), 2), "side": plan.side},
        "selection": {"mode": "nearest_center", "radius_m": round(tgt_dist + 1.5, 2)},
        "camera_mount": camera_mount(plan.poses[0]),
        "settings": dataclasses.asdict(s),
    }
    return SceneRender(plan, sprites, bank, scene, backdrop, s, info)


def _backdrop(s: ScenesSettings, camera: str, kind: str, plate: Optional[np.ndarray]):
    """``pose -> (background BGR, its depth)``: vtest.avi's plate, or a floor cast from the pose."""
    if kind == "vtest" and plate is None:
        raise ValueError(f"make_scene: the {camera} background is vtest: pass plate (vtest.avi's empty plate)")
    plate = plate if kind == "vtest" else None
    rays = camera_rays(s)

    def backdrop(pose):
        if plate is not None:
            return plate, ground_depth(pose, s, rays)[0]
        return floor_background(pose, s, rays)
    return backdrop


def _choose_plan(scene, trajs, camera: str, s: ScenesSettings, rng, bank: SpriteBank, backdrop, sim_settings):
    """The plan (and sprites) of the target seen longest among a few candidates whose target
    is nearest the image centre in the first ``SELECTION_FRAMES`` frames."""
    plan = sprites = None
    tried, best = 0, -1
    for cand in plan_candidates(scene, trajs, camera, s, rng):
        tried += 1
        done = finish_plan(cand, s, rng, sim_settings)
        if done is None:
            continue
        cand, n_seen = done
        spr = assign_sprites(cand, scene, bank, s, rng)
        ok = True
        for k in range(min(SELECTION_FRAMES, len(cand.times))):
            bg, bgd = backdrop(cand.poses[k])
            if nearest_centre(ground_truth(render_plan_frame(cand, k, spr, bank, bg, bgd, s), s), s) != cand.target:
                ok = False
                break
        # The target seen for (nearly) the whole window is best; else the longest of a few.
        if ok and n_seen > best:
            plan, sprites, best = cand, spr, n_seen
            if n_seen >= SEEN_ENOUGH * s.window_frames:
                break
        if plan is not None and tried >= MAX_TARGET_TRIES // 4:
            break
    if plan is None:
        raise ValueError(f"{scene.name}: none of {tried} target candidates stays in view for "
                         f"min_target_s = {s.min_target_s} s and is nearest the image centre in the "
                         f"first {SELECTION_FRAMES} frames")
    return plan, sprites


class SceneRender:
    """A planned scene. ``frames()`` renders it frame by frame (colour, depth, intrinsics and
    robot pose per :class:`Frame`) and collects its ground truth: after the last frame,
    ``persons_rows`` (MOT15 rows), ``group_frames``, ``target_rows`` and ``info`` (scene.json,
    with the target's occlusion counts) are complete."""

    def __init__(self, plan, sprites: dict, bank: SpriteBank, scene, backdrop, s: ScenesSettings, info: dict):
        self.plan, self.sprites, self.bank, self.scene, self.backdrop, self.settings = plan, sprites, bank, scene, backdrop, s
        self.info = info
        self.persons_rows: list = []
        self.group_frames: list = []
        self.target_rows: list = []

    def __len__(self) -> int:
        return len(self.plan.times)

    def frames(self):
        plan, s = self.plan, self.settings
        intr = intrinsics_of(s)
        self.persons_rows, self.group_frames, self.target_rows = [], [], []
        occluded_prev, occlusions, hidden_frames = False, 0, 0
        for k in range(len(plan.times)):
            bg, bgd = self.backdrop(plan.poses[k])
            r = render_plan_frame(plan, k, self.sprites, self.bank, bg, bgd, s)
            gt = ground_truth(r, s)
            f = k + 1
            self.persons_rows += [f"{f},{pid},{b[0]:.2f},{b[1]:.2f},{b[2] - b[0]:.2f},{b[3] - b[1]:.2f},1,-1,-1,-1"
                                  for pid, b in gt]
            ids = [pid for pid, _ in gt]
            self.group_frames.append({"frame": f, "groups": [{"id": gi, "members": m}
                                                             for gi, m in self.scene.true_groups(ids)]})
            tb = dict(gt).get(plan.target)
            self.target_rows.append(f"{f}," if tb is None else
                                    f"{f},{tb[0]:.2f},{tb[1]:.2f},{tb[2] - tb[0]:.2f},{tb[3] - tb[1]:.2f}")
            ti = next((i for i, p in enumerate(r.placed) if p.pid == plan.target), None)
            occluded = ti is not None and r.in_image[ti] >= s.min_visible and r.visible[ti] < s.min_visible
            occlusions += int(occluded and not occluded_prev)
            occluded_prev = occluded
            hidden_frames += int(tb is None)
            self.info.update(target_occlusions=occlusions, target_hidden_frames=hidden_frames)
            yield Frame(index=k, t=round(k / s.render_hz, 6), bgr=r.bgr, depth=r.depth, intrinsics=intr,
                        robot_pose=robot_pose(plan.poses[k]))


def robot_pose(pose: CameraPose) -> dict:
    """The recorded robot pose (``runtime.pose.source: frame``): the robot stands under the
    camera, heading where it looks (see :func:`camera_mount`)."""
    return {"x": round(pose.x, 6), "y": round(pose.y, 6), "yaw": round(pose.yaw, 9)}


def camera_mount(pose: CameraPose) -> dict:
    """``reid.transform`` extrinsics of the scene camera on that robot: ``height`` above the
    base, pitched down by ``pitch`` (REP-103 optical axes: roll -90 - pitch, yaw -90)."""
    return {"camera_translation": [0.0, 0.0, round(pose.height, 6)],
            "camera_rpy_deg": [round(-90.0 - math.degrees(pose.pitch), 6), 0.0, -90.0]}


def eval_config(cfg, scene: dict, tracker: Optional[str]):
    """``cfg`` for a scene run: the tracker, the target selected nearest the image centre,
    every frame processed in order at the main loop rate, only frames.jsonl written; a scene
    that records its robot poses also gives its camera mount (reid.transform)."""
    reid = dataclasses.replace(cfg.reid, selection=dataclasses.replace(
        cfg.reid.selection, mode="nearest_center", radius_m=float(scene["selection"]["radius_m"]),
        require_depth=False))
    tracking = cfg.tracking if tracker is None else dataclasses.replace(cfg.tracking, tracker=tracker)
    runtime = dataclasses.replace(cfg.runtime, realtime=False, pace_ordered=True,
                                  rate_hz=float(scene["window"]["render_hz"]))
    if "camera_mount" in scene:   # the robot's poses are recorded with the frames
        reid = dataclasses.replace(reid, transform=dataclasses.replace(reid.transform, **scene["camera_mount"]))
        runtime = dataclasses.replace(runtime, pose=dataclasses.replace(runtime.pose, source="frame"))
    outputs = dataclasses.replace(cfg.outputs, jsonl=True, save_video=False, mcap=False, zmq=False)
    return dataclasses.replace(cfg, reid=reid, tracking=tracking, runtime=runtime, outputs=outputs)


def eval_scene(scene_dir: str, cfg, tracker: Optional[str] = None, out_dir: Optional[str] = None,
               frames_jsonl: Optional[str] = None, runner=None) -> dict:
    """Run the pipeline on a made scene and score it (see the module doc).

    ``runner(cfg, source_uri, out_dir) -> summary`` runs the whole pipeline (the CLI and the
    bench pass ``edge_app.runtime.entry.run_pipeline``: composing the pipeline is the
    runtime's job, and eval never imports runtime). ``frames_jsonl`` scores an existing run
    instead."""
    from edge_app.tracking.mot_io import MotTable, read_mot
    from edge_app.eval.mot import Sequence, score_sequences

    scene = read_scene_json(scene_dir)
    run_cfg = eval_config(cfg, scene, tracker)
    name = run_cfg.tracking.tracker
    if frames_jsonl is None:
        if runner is None:
            raise ValueError("eval_scene needs runner= (the pipeline) or frames_jsonl= (a finished run)")
        out_dir = out_dir or os.path.join(scene_dir, f"run-{name}")
        summary = runner(run_cfg, os.path.join(scene_dir, RECORDING), out_dir)
        frames_jsonl = os.path.join(out_dir, "frames.jsonl")
    else:
        summary = None
    records = read_frames_jsonl(frames_jsonl)
    n = int(scene["window"]["frames"])
    missing = [f for f in range(n) if f not in records]
    gt = read_mot(os.path.join(scene_dir, GT_PERSONS))
    rows, predicted, target_boxes = [], {}, {}
    for idx, rec in sorted(records.items()):
        f = idx + 1
        persons = [(int(p["id"]), np.asarray(p["box"], np.float64)) for p in rec.get("persons", [])
                   if p.get("id") is not None]
        for pid, b in persons:
            rows.append((f, pid, b[0], b[1], b[2] - b[0], b[3] - b[1], float(1.0)))
        predicted[f] = (persons, [(int(g["id"]), [int(m) for m in g["members"]]) for g in rec.get("groups", [])])
        tid = (rec.get("target") or {}).get("id")
        target_boxes[f] = dict(persons).get(int(tid)) if tid is not None else None
    arr = np.array(rows, dtype=np.float64).reshape(-1, 7)
    result = MotTable(arr[:, 0].astype(int), arr[:, 1].astype(int), arr[:, 2:6], arr[:, 6])
    mot = score_sequences([Sequence(scene["scene"], gt, result, n)])["OVERALL"]
    gt_groups = read_gt_groups(scene_dir)
    groups = score_groups(gt, gt_groups, predicted, n)
    size = (int(scene["intrinsics"]["width"]), int(scene["intrinsics"]["height"]))
    exact = score_groups(gt, gt_groups, exact_box_groups(gt, n, size, cfg.groups), n)
    target = score_target(read_gt_target(scene_dir), target_boxes, cfg.eval.target_success_px,
                          float(scene["window"]["render_hz"]))
    figures = {
        "scene": scene["scene"], "camera": scene["camera"], "seed": scene["seed"], "tracker": name,
        "frames": n, "frames_missing": len(missing), "target_occlusions": scene["target_occlusions"],
        "mota": mot["MOTA"], "idf1": mot["IDF1"], "hota": mot["HOTA"], "id_switches": mot["IDs"],
        # No true group in the window: recall, hence F1, is undefined (not 0).
        "group_f1_23": _defined(groups, "f1_23"), "group_f1_1": _defined(groups, "f1_1"),
        "group_mota": groups["mot"]["MOTA"] if groups["true_groups"] else None,
        "group_f1_23_exact": _defined(exact, "f1_23"), "group_f1_1_exact": _defined(exact, "f1_1"),
        **target,
        "persons": mot, "groups": groups, "groups_exact_boxes": exact,
    }
    if summary is not None:
        figures["hz"] = summary.get("hz", summary.get("achieved_hz"))
    return figures


def _defined(group_figures: dict, key: str):
    return group_figures[key] if group_figures["true_groups"] else None


TABLE_COLUMNS = (("scene", "scene", "{}"), ("camera", "camera", "{}"), ("tracker", "tracker", "{}"),
                 ("MOTA", "mota", "{:.3f}"), ("IDF1", "idf1", "{:.3f}"), ("HOTA", "hota", "{:.3f}"),
                 ("grpF1", "group_f1_23", "{:.3f}"), ("grpF1exact", "group_f1_23_exact", "{:.3f}"),
                 ("grpMOTA", "group_mota", "{:.3f}"), ("target", "target_success_rate", "{:.3f}"),
                 ("lost", "target_losses", "{}"), ("recov", "target_recoveries", "{}"),
                 ("reid_s", "reid_delay_s_mean", "{:.1f}"))


def _cell(fmt: str, v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return fmt.format(v)


def format_scene_table(figures) -> str:
    """One row per scene run (``figures``: one eval_scene dict or a list of them)."""
    rows = figures if isinstance(figures, list) else [figures]
    head = [c[0] for c in TABLE_COLUMNS]
    body = [[_cell(fmt, r.get(key)) for _, key, fmt in TABLE_COLUMNS] for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    line = lambda cells: "  ".join(c.rjust(w) for c, w in zip(cells, widths))  # noqa: E731
    return "\n".join([line(head)] + [line(b) for b in body])
