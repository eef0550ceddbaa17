"""Target geometry: transform round trips, the default camera mounting, the target filter."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from edge_app.reid import geometry as g
from edge_app.reid.settings import TransformSettings
from edge_app.reid.target_filter import TargetFilter

angles = st.floats(-math.pi, math.pi, allow_nan=False)
coords = st.floats(-50, 50, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(angles, angles, angles, coords, coords, coords)
def test_transform_round_trip(r, p, y, tx, ty, tz):
    t = g.make_transform(g.rpy_matrix(r, p, y), (tx, ty, tz))
    pts = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 10.0]])
    back = g.transform_points(g.invert(t), g.transform_points(t, pts))
    np.testing.assert_allclose(back, pts, atol=1e-9)
    np.testing.assert_allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(angles, angles, angles)
def test_quaternion_matches_rpy(r, p, y):
    rot = g.rpy_matrix(r, p, y)
    # quaternion of rot (Shepperd's method via the largest diagonal term, here through scipy)
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(rot).as_quat()  # x, y, z, w
    np.testing.assert_allclose(g.quaternion_matrix(*q), rot, atol=1e-9)


def test_default_camera_mounting_maps_optical_axes_to_base():
    t = g.camera_to_robot(TransformSettings())
    # 2 m straight ahead of a camera 1.2 m high is 2 m in front of the robot at 1.2 m
    np.testing.assert_allclose(g.transform_points(t, [0.0, 0.0, 2.0]), [2.0, 0.0, 1.2], atol=1e-12)
    np.testing.assert_allclose(g.transform_points(t, [1.0, 0.0, 0.0]), [0.0, -1.0, 1.2], atol=1e-12)  # right
    np.testing.assert_allclose(g.transform_points(t, [0.0, 1.0, 0.0]), [0.0, 0.0, 0.2], atol=1e-12)   # down


def test_target_to_map_through_robot_pose():
    geo = g.TargetGeometry(TransformSettings())
    pose = g.pose_from_message({"x": 5.0, "y": -1.0, "yaw": math.pi / 2})
    # robot at (5,-1) facing +y; person 2 m ahead -> (5, 1) in the map
    np.testing.assert_allclose(geo.to_map([0.0, 0.0, 2.0], pose), [5.0, 1.0, 1.2], atol=1e-12)
    np.testing.assert_allclose(geo.to_map([0.0, 0.0, 2.0], None), [2.0, 0.0, 1.2], atol=1e-12)
    assert geo.to_map([np.nan, 0, 1], pose) is None and geo.to_map(None) is None
    quat = g.pose_from_message({"position": [5.0, -1.0, 0.0],
                                "orientation": [0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)]})
    np.testing.assert_allclose(quat, pose, atol=1e-12)
    np.testing.assert_allclose(g.invert(pose) @ pose, np.eye(4), atol=1e-12)


def test_bad_pose_message_is_named():
    with pytest.raises(ValueError, match="robot pose"):
        g.pose_from_message({"x": 1.0})
    with pytest.raises(ValueError, match="4x4"):
        g.pose_from_message(np.eye(3))
    with pytest.raises(ValueError, match="quaternion"):
        g.pose_from_message({"position": [0, 0, 0], "orientation": [0, 0, 0, 0]})


def test_filter_tracks_constant_velocity_and_coasts_out():
    s = TransformSettings(measurement_std=0.05, max_coast_s=1.0, process_accel=0.3)
    f = TargetFilter(s)
    assert f.step(0.0, None) == (None, None)
    rng = np.random.default_rng(0)
    v = np.array([1.0, -0.5, 0.0])
    for i in range(40):
        t = i * 0.2
        pos, vel = f.step(t, np.array([1.0, 2.0, 0.9]) + v * t + rng.normal(0, 0.05, 3))
    np.testing.assert_allclose(vel, v, atol=0.15)
    np.testing.assert_allclose(pos, np.array([1.0, 2.0, 0.9]) + v * 7.8, atol=0.1)
    pos2, _ = f.step(8.2, None)  # predicted through a missed measurement
    np.testing.assert_allclose(pos2, np.array([1.0, 2.0, 0.9]) + v * 8.2, atol=0.15)
    assert f.step(9.0, None) == (None, None)  # more than max_coast_s unmeasured
