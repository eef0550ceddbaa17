"""Planning a benchmark scene: which person is the target, over which window, where the
camera is each frame, which walkers cross between camera and target, and which sprite each
person wears; then one frame of a plan rendered with its ground truth."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from edge_app.eval.sim import Scene
from edge_app.eval.scenes_settings import ScenesSettings
from edge_app.eval.sprites import CROWD, LOOK_ALIKE, TARGET, Sprite, SpriteBank
from edge_app.eval.scene_camera import Trajectory, following_poses, look_away_window, still_pose
from edge_app.eval.compositor import Placed, Rendered, place_person, render

CROSSER_ID_BASE = 100_000   # ids of the walkers added to cross between camera and target
MAX_TARGET_TRIES = 40      # target candidates tried before giving up
CROSSING_TAIL_S = 2.0      # frames kept after the target leaves the view; last crossing this early

@dataclass
class Plan:
    target: int
    t0: float
    times: np.ndarray
    poses: list
    people: dict          # pid -> Trajectory (crossers included)
    crossers: list        # [{"id", "t", "point"}]
    side: int


def _crossers(target: Trajectory, times, poses, s: ScenesSettings, rng, t_end: float) -> tuple[dict, list]:
    """Walkers passing between camera and target at times spread evenly before ``t_end``."""
    t_first = times[0] + s.first_crossing_s
    t_last = t_end - CROSSING_TAIL_S
    if s.target_crossings == 0:
        return {}, []
    if t_last <= t_first:  # a short stay in view: spread over its middle instead
        t_first, t_last = times[0] + 0.3 * (t_end - times[0]), times[0] + 0.9 * (t_end - times[0])
    at = np.linspace(t_first, t_last, s.target_crossings + 2)[1:-1] if s.target_crossings > 1 \
        else np.array([(t_first + t_last) / 2])
    out, info = {}, []
    for k, tk in enumerate(at):
        fi = int(np.argmin(np.abs(times - tk)))
        tk = float(times[fi])
        cam = np.array([poses[fi].x, poses[fi].y])
        tgt = target.at(tk)
        sight = tgt - cam
        point = cam + s.crossing_depth_fraction * sight
        perp = np.array([-sight[1], sight[0]]) / max(np.hypot(*sight), 1e-9)
        perp = perp * (1 if (k + int(rng.integers(2))) % 2 == 0 else -1)
        half = s.crossing_length_m / 2
        dt = half / s.crossing_speed_mps
        pid = CROSSER_ID_BASE + k
        hold_t, hold_xy = _hold(target, times, poses, fi, s)
        out[pid] = Trajectory(pid, np.r_[tk - dt, hold_t, hold_t[-1] + dt],
                              np.vstack([point - half * perp, hold_xy, hold_xy[-1] + half * perp]))
        info.append({"id": pid, "t": round(tk - times[0], 3), "point": [round(float(v), 3) for v in point]})
    return out, info


def _hold(target: Trajectory, times, poses, fi: int, s: ScenesSettings) -> tuple[np.ndarray, np.ndarray]:
    """A crosser's positions while it walks in the line of sight (``crossing_hold_s`` from frame
    ``fi`` on): the point at ``crossing_depth_fraction`` of the way from the camera to the
    target, frame by frame (one point, frame ``fi``'s, without a hold)."""
    n = int(round(s.crossing_hold_s * s.render_hz))
    ks = range(fi, min(fi + n, len(times) - 1) + 1)
    pts = [np.array([poses[j].x, poses[j].y]) + s.crossing_depth_fraction * (
        target.at(float(times[j])) - np.array([poses[j].x, poses[j].y])) for j in ks]
    return np.array([float(times[j]) for j in ks]), np.stack(pts)


def plan_candidates(scene: Scene, trajs: dict, camera: str, s: ScenesSettings, rng):
    """Candidate plans (target, window, camera path), best first."""
    dt = 1.0 / s.render_hz
    window = s.window_frames * dt
    spans = {pid: tr.span for pid, tr in trajs.items()}
    cands = [pid for pid, (a, b) in spans.items() if b - a >= s.min_target_s]
    if not cands:
        raise ValueError(f"{scene.name}: nobody is annotated for {s.min_target_s} s (min_target_s)")
    cover = np.array([min(spans[p][1] - spans[p][0], window) for p in cands])
    order = np.lexsort((rng.random(len(cands)), -np.round(cover / max(cover.max(), 1e-9), 1)))
    from edge_app.eval.sim import main_walking_axis

    axis = main_walking_axis(scene)
    for idx in order[:MAX_TARGET_TRIES]:
        pid = cands[idx]
        tr = trajs[pid]
        t0 = spans[pid][0]
        n = int(min(s.window_frames, math.floor((spans[pid][1] - t0) / dt) + 1))
        times = t0 + dt * np.arange(n)
        side = 1 if rng.random() < 0.5 else -1
        if camera == "still":
            poses = [still_pose(tr, t0, side, axis, s)] * n
        else:
            poses = following_poses(tr, times, axis, s)
        people = {p: t for p, t in trajs.items() if t.span[1] >= times[0] and t.span[0] <= times[-1]}
        yield Plan(pid, t0, times, poses, people, [], side)


_BOX_SPRITE = Sprite(np.zeros((100, 35, 3), np.uint8), np.full((100, 35), 255, np.uint8), "")  # box geometry only


def target_visibility(plan: Plan, s: ScenesSettings, sim_settings) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, from box geometry alone (no sprites): is the target in view (inside the
    image and within the depth camera's ``max_depth_m``: farther, OCBP has no 3-D position
    for it), and is it seen (unoccluded box share >= ``min_visible``, as eval.sim's raster
    counts it)."""
    from edge_app.eval.sim import visible_fraction

    shape = _BOX_SPRITE
    inside = np.zeros(len(plan.times), bool)
    seen = np.zeros(len(plan.times), bool)
    for k, t in enumerate(plan.times):
        placed = [p for p in (place_person(pid, tr.at(float(t)), plan.poses[k], shape, s)
                              for pid, tr in plan.people.items() if tr.present(float(t))) if p is not None]
        ti = next((i for i, p in enumerate(placed) if p.pid == plan.target), None)
        if ti is None:
            continue
        inside[k] = _box_in_image(placed[ti], s) and placed[ti].depth <= s.max_depth_m
        boxes = np.array([p.rect for p in placed], np.float64)
        vis = visible_fraction(boxes, np.array([p.depth for p in placed]), sim_settings)
        seen[k] = inside[k] and vis[ti] >= s.min_visible
    return inside, seen


def _target_in_image(plan: Plan, k: int, s: ScenesSettings) -> bool:
    tr, t = plan.people[plan.target], float(plan.times[k])
    p = place_person(plan.target, tr.at(t), plan.poses[k], _BOX_SPRITE, s) if tr.present(t) else None
    return p is not None and _box_in_image(p, s)


def _box_in_image(p: Placed, s: ScenesSettings) -> bool:
    x1, y1, x2, y2 = p.rect
    area = max(0, min(x2, s.image_width) - max(x1, 0)) * max(0, min(y2, s.image_height) - max(y1, 0))
    return area >= s.min_visible * (x2 - x1) * (y2 - y1) and \
        min(y2, s.image_height) - max(y1, 0) >= s.min_box_height_px


def finish_plan(plan: Plan, s: ScenesSettings, rng, sim_settings) -> Optional[tuple[Plan, int]]:
    """Cut the window to the target's first stay in the image (plus a tail) and add the
    crossing walkers while it is seen; returns (plan, frames seen) or None when the stay is
    shorter than ``min_target_s``."""
    inside, seen = target_visibility(plan, s, sim_settings)
    if not inside[0]:
        return None
    away = look_away_window(s)   # out of view because the robot looked away: the stay goes on
    stay = inside.copy()
    if away is not None:
        rel = plan.times - plan.times[0]
        stay |= (rel >= away[0]) & (rel < away[1])
    end = int(np.argmin(stay)) if not stay.all() else len(stay)   # first frame out of view
    if end / s.render_hz < s.min_target_s:
        return None
    # A tail shows the target leaving the image; one that walked out of depth range is still
    # in the image (it would be annotated there): the window ends at once.
    out_of_image = end < len(inside) and not _target_in_image(plan, end, s)
    keep = min(len(inside), end + int(round(CROSSING_TAIL_S * s.render_hz))) if out_of_image else end
    times, poses = plan.times[:keep], plan.poses[:keep]
    people = {p: tr for p, tr in plan.people.items() if tr.span[1] >= times[0] and tr.span[0] <= times[-1]}
    extra, info = _crossers(plan.people[plan.target], times, poses, s, rng, float(plan.times[end - 1]))
    people.update(extra)
    return Plan(plan.target, plan.t0, times, poses, people, info, plan.side), int(seen[:end].sum())


def assign_sprites(plan: Plan, scene: Scene, bank: SpriteBank, s: ScenesSettings, rng) -> dict:
    """pid -> sprite identity (see the module doc)."""
    targets, looks, crowd = bank.of_kind(TARGET), bank.of_kind(LOOK_ALIKE), bank.of_kind(CROWD)
    if not targets or not looks:
        raise ValueError("sprite bank: needs the ccf target and look-alike identities")
    crowd = crowd or looks
    out = {plan.target: targets[0]}
    for k, c in enumerate(plan.crossers):
        out[c["id"]] = looks[k % len(looks)]
    tgt = plan.people[plan.target]
    near = []
    for pid, tr in plan.people.items():
        if pid in out:
            continue
        ts = [t for t in plan.times if tr.present(t) and tgt.present(t)]
        if ts:
            near.append((float(np.mean([np.hypot(*(tr.at(t) - tgt.at(t))) for t in ts])), pid))
    for k, (_, pid) in enumerate(sorted(near)[: s.look_alike_distractors]):
        out[pid] = looks[(k + len(plan.crossers)) % len(looks)]
    pool = [crowd[i] for i in rng.permutation(len(crowd))]
    nxt = 0
    for g in scene.groups:
        members = [p for p in g if p in plan.people and p not in out]
        if len(members) >= 2 and rng.random() < s.group_shared_style:
            for p in members:
                out[p] = pool[nxt % len(pool)]
            nxt += 1
    for pid in sorted(plan.people):
        if pid not in out:
            out[pid] = pool[nxt % len(pool)]
            nxt += 1
    return out


def _sprite_at(bank: SpriteBank, identity: str, pid: int, k: int, n_frames: int, s: ScenesSettings) -> Sprite:
    crops = bank.identities[identity]
    if bank.kinds[identity] == TARGET:  # the target's moments in order over the window
        return crops[min(len(crops) - 1, k * len(crops) // max(n_frames, 1))]
    return crops[(k // s.sprite_change_frames + pid) % len(crops)]


def render_plan_frame(plan: Plan, k: int, sprites: dict, bank: SpriteBank, background, bg_depth,
                      s: ScenesSettings) -> Rendered:
    t = float(plan.times[k])
    pose = plan.poses[k]
    placed = []
    for pid in sorted(plan.people):
        tr = plan.people[pid]
        if not tr.present(t):
            continue
        p = place_person(pid, tr.at(t), pose, _sprite_at(bank, sprites[pid], pid, k, len(plan.times), s), s)
        if p is not None:
            placed.append(p)
    return render(background, bg_depth, placed, s)


def ground_truth(r: Rendered, s: ScenesSettings) -> list[tuple[int, np.ndarray]]:
    """(pid, box) of the people seen well enough (``min_visible``, ``min_box_height_px``)."""
    out = []
    for i, p in enumerate(r.placed):
        b = r.boxes[i]
        if r.visible[i] >= s.min_visible and (b[3] - b[1]) >= s.min_box_height_px:
            out.append((p.pid, b))
    return out


def nearest_centre(gt: list, s: ScenesSettings) -> Optional[int]:
    if not gt:
        return None
    d = [np.hypot((b[0] + b[2]) / 2 - s.image_width / 2, (b[1] + b[3]) / 2 - s.image_height / 2) for _, b in gt]
    return gt[int(np.argmin(d))][0]
