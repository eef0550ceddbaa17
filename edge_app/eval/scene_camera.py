"""Where the benchmark scenes' camera is: people's trajectories (resampled ETH/UCY
annotations) and the robot controller (a still camera beside the target's path, or a robot
following the target at ``follow_distance_m``), plus the camera intrinsics of a scene."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from edge_app.eval.sim import CameraPose, Scene
from edge_app.eval.scenes_settings import ScenesSettings
from edge_app.types import Intrinsics

MIN_HEADING_M = 0.2        # a displacement shorter than this gives no walking direction
HEADING_WINDOW_S = 1.0     # walking direction = displacement over this long

@dataclass
class Trajectory:
    """A person's ground positions over time (linear between samples)."""

    pid: int
    t: np.ndarray    # [K] seconds, increasing
    xy: np.ndarray   # [K, 2] metres

    @property
    def span(self) -> tuple[float, float]:
        return float(self.t[0]), float(self.t[-1])

    def present(self, t: float) -> bool:
        return self.t[0] - 1e-9 <= t <= self.t[-1] + 1e-9

    def at(self, t: float) -> np.ndarray:
        return np.array([np.interp(t, self.t, self.xy[:, 0]), np.interp(t, self.t, self.xy[:, 1])])

    def heading(self, t: float) -> Optional[np.ndarray]:
        """Unit walking direction around ``t`` (None when standing)."""
        lo, hi = max(t - HEADING_WINDOW_S / 2, self.t[0]), min(t + HEADING_WINDOW_S / 2, self.t[-1])
        d = self.at(hi) - self.at(lo)
        n = float(np.hypot(*d))
        return d / n if n >= MIN_HEADING_M * (hi - lo) / HEADING_WINDOW_S and n > 1e-6 else None


def trajectories(scene: Scene, interval_s: float) -> dict[int, Trajectory]:
    """Every pedestrian's trajectory, time 0 at the scene's first annotated frame."""
    t_all = (scene.frames - int(scene.frame_numbers[0])) / scene.step * interval_s
    out = {}
    for pid in np.unique(scene.ids):
        rows = np.flatnonzero(scene.ids == pid)
        rows = rows[np.argsort(t_all[rows], kind="stable")]
        out[int(pid)] = Trajectory(int(pid), t_all[rows], scene.positions[rows])
    return out


# --------------------------------------------------------------------------- camera

def _pose(pos, heading, s: ScenesSettings) -> CameraPose:
    return CameraPose(float(pos[0]), float(pos[1]), s.camera_height_m,
                      math.atan2(float(heading[1]), float(heading[0])), math.radians(s.pitch_deg))


def _rotate(v: np.ndarray, deg: float) -> np.ndarray:
    c, sn = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([c * v[0] - sn * v[1], sn * v[0] + c * v[1]])


def still_pose(target: Trajectory, t0: float, side: int, fallback_heading: np.ndarray,
               s: ScenesSettings) -> CameraPose:
    """Standing ``still_start_distance_m`` from the target at ``t0``, looking at it, at
    ``still_angle_deg`` to its walking direction (``side`` = +1 / -1)."""
    h = target.heading(t0 + HEADING_WINDOW_S / 2)
    h = fallback_heading if h is None else h
    view = _rotate(h, side * s.still_angle_deg)
    return _pose(target.at(t0) - s.still_start_distance_m * view, view, s)


FOLLOW_SUBSTEPS = 10       # control steps per rendered frame of the following robot


def following_poses(target: Trajectory, times: np.ndarray, fallback_heading: np.ndarray,
                    s: ScenesSettings) -> list[CameraPose]:
    """A differential-drive robot that follows the target at ``follow_distance_m``.

    It turns to face the target and drives to keep the follow distance: forward while the
    target is farther (or walks away), backward while it is nearer (or comes closer), within
    speed, acceleration and turn-rate limits of a mobile base. It starts ``follow_distance_m``
    behind the target, facing it, at its walking speed. (A camera put behind the target's
    walking direction each frame instead circles a target shuffling in place, at up to
    3 m/s and 125 deg/s on ETH: no robot moves so.)"""
    dt = 1.0 / s.render_hz / FOLLOW_SUBSTEPS
    tau = s.follow_response_s
    w_max, dw_max = math.radians(s.follow_max_yaw_rate_dps), math.radians(s.follow_max_yaw_accel_dps2)
    heading = target.heading(float(times[0]) + HEADING_WINDOW_S / 2)
    heading = fallback_heading if heading is None else heading
    pos = target.at(float(times[0])) - s.follow_distance_m * heading
    yaw = math.atan2(float(heading[1]), float(heading[0]))
    walk = (target.at(float(times[0]) + HEADING_WINDOW_S) - target.at(float(times[0]))) / HEADING_WINDOW_S
    v, w = float(np.clip(walk @ heading, 0.0, s.follow_max_speed_mps)), 0.0
    poses = [_pose(pos, np.array([math.cos(yaw), math.sin(yaw)]), s)]
    for t_prev in times[:-1]:
        for i in range(FOLLOW_SUBSTEPS):
            t = float(t_prev) + i * dt
            goal = target.at(t)
            to_goal = goal - pos
            dist = float(np.hypot(*to_goal))
            bearing = math.atan2(float(to_goal[1]), float(to_goal[0])) - yaw + _look_away(t - float(times[0]), s)
            bearing = math.atan2(math.sin(bearing), math.cos(bearing))
            away = (target.at(t + dt) - goal) / dt @ (to_goal / max(dist, 1e-9))
            v_cmd = np.clip((away + (dist - s.follow_distance_m) / tau) * math.cos(bearing),
                            -s.follow_max_speed_mps, s.follow_max_speed_mps)
            w_cmd = np.clip(bearing / tau, -w_max, w_max)
            v += float(np.clip(v_cmd - v, -s.follow_max_accel_mps2 * dt, s.follow_max_accel_mps2 * dt))
            w += float(np.clip(w_cmd - w, -dw_max * dt, dw_max * dt))
            pos = pos + v * dt * np.array([math.cos(yaw), math.sin(yaw)])
            yaw += w * dt
        poses.append(_pose(pos, np.array([math.cos(yaw), math.sin(yaw)]), s))
    return poses


def _look_away(t: float, s: ScenesSettings) -> float:
    """The heading offset (rad) the following robot turns to at ``t`` s into the window
    (``look_away_s``): it looks elsewhere for ``look_away_hold_s``, then at the target again."""
    if s.look_away_s <= 0 or not s.look_away_s <= t < s.look_away_s + s.look_away_hold_s:
        return 0.0
    return math.radians(s.look_away_deg)


def look_away_window(s: ScenesSettings) -> Optional[tuple[float, float]]:
    """``(start, end)`` s into the window where the target may be out of view because the
    robot looked away (the hold plus as long again to turn back and find it), or None."""
    if s.look_away_s <= 0:
        return None
    turn_s = 2.0 * s.look_away_deg / max(s.follow_max_yaw_rate_dps, 1e-6)
    return s.look_away_s, s.look_away_s + s.look_away_hold_s + turn_s


def framing_pitch_deg(camera_height_m: float, person_height_m: float, distance_m: float) -> float:
    """Downward pitch that centres a standing person ``distance_m`` ahead in the vertical
    field of view: the mean of the angles below (feet) and above (head) the horizon."""
    below = math.atan2(camera_height_m, distance_m)
    above = math.atan2(person_height_m - camera_height_m, distance_m)
    return math.degrees((below - above) / 2.0)


def intrinsics_of(s: ScenesSettings) -> Intrinsics:
    return Intrinsics(s.focal_px, s.focal_px, s.image_width / 2.0, s.image_height / 2.0,
                      s.image_width, s.image_height)
