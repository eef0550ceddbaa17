"""The made-scene events that test the target's exit rule on a following robot
(eval.scene_camera look_away_*, eval.scene_plan crossing_hold_s): geometry only, no models."""
import math

import numpy as np

from edge_app.eval.scene_camera import Trajectory, following_poses, look_away_window
from edge_app.eval.scene_plan import _crossers
from edge_app.eval.scenes_settings import ScenesSettings

HZ = 5.0


def _walker(speed=1.3, seconds=16.0):
    t = np.array([0.0, seconds])
    return Trajectory(1, t, np.array([[0.0, 0.0], [speed * seconds, 0.0]]))


def _bearing_error_deg(pose, target_xy) -> float:
    d = target_xy - np.array([pose.x, pose.y])
    e = math.atan2(d[1], d[0]) - pose.yaw
    return abs(math.degrees(math.atan2(math.sin(e), math.cos(e))))


def test_the_robot_looks_away_for_the_hold_and_then_faces_the_target_again():
    """Outside the look-away the robot faces the target (within a few degrees); during it, the
    target is farther off its view axis than half the 80 deg horizontal field of view (so it
    leaves the image at a side), and after the window it is framed again (within 20 deg)."""
    s = ScenesSettings(follow_distance_m=1.0, look_away_s=6.0, look_away_deg=80.0, look_away_hold_s=2.0)
    target, times = _walker(), np.arange(0.0, 16.0, 1.0 / HZ)
    poses = following_poses(target, times, np.array([1.0, 0.0]), s)
    err = np.array([_bearing_error_deg(p, target.at(float(t))) for p, t in zip(poses, times)])
    start, end = look_away_window(s)
    assert err[times < start].max() < 10.0
    assert err[(times >= start) & (times < start + s.look_away_hold_s + 0.5)].max() > 40.0
    assert err[times >= end].max() < 20.0     # framed again (half the field of view is 40 deg)
    plain = following_poses(target, times, np.array([1.0, 0.0]), ScenesSettings(follow_distance_m=1.0))
    assert max(_bearing_error_deg(p, target.at(float(t))) for p, t in zip(plain, times)) < 10.0
    assert look_away_window(ScenesSettings()) is None


def test_a_crosser_with_a_hold_stays_in_the_line_of_sight_for_the_hold():
    """With crossing_hold_s the crosser walks in, then stands at crossing_depth_fraction of the
    camera-target line in every frame of the hold, then walks out; without it, it walks the
    straight line through the same point at the same time."""
    target, times = _walker(), np.arange(0.0, 16.0, 1.0 / HZ)
    for hold in (0.0, 3.0):
        s = ScenesSettings(follow_distance_m=1.0, target_crossings=1, crossing_hold_s=hold)
        poses = following_poses(target, times, np.array([1.0, 0.0]), s)
        out, info = _crossers(target, times, poses, s, np.random.default_rng(0), float(times[-1]))
        (pid, tr), = out.items()
        t0 = info[0]["t"]
        k0 = int(round(t0 * HZ))
        for k in range(k0, k0 + int(hold * HZ) + 1):
            cam = np.array([poses[k].x, poses[k].y])
            want = cam + s.crossing_depth_fraction * (target.at(float(times[k])) - cam)
            assert np.linalg.norm(tr.at(float(times[k])) - want) < 1e-6
        assert abs(tr.span[1] - tr.span[0] - (s.crossing_length_m / s.crossing_speed_mps + hold)) < 1e-6
