"""Constant-velocity Kalman filter of the target's 3-D position in the map frame.

State ``[x, y, z, vx, vy, vz]``; white-noise acceleration process model; position
measurements. Time steps come from frame timestamps, so a dropped frame is just a
longer step. The filtered position is withheld after ``max_coast_s`` without a
measurement (a stale position must not steer the robot).
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from edge_app.reid.settings import TransformSettings
from edge_app.tracking.kalman import KalmanFilter, constant_velocity_model


class TargetFilter:
    def __init__(self, settings: TransformSettings):
        self.settings = settings
        self.x: Optional[np.ndarray] = None
        self.p: Optional[np.ndarray] = None
        self.t: Optional[float] = None
        self.t_measured: Optional[float] = None

    def reset(self) -> None:
        self.x = self.p = self.t = self.t_measured = None

    def _predict(self, dt: float) -> None:
        # dt varies frame to frame, so F (and the white-noise-acceleration Q) are built per step.
        kf = KalmanFilter(*constant_velocity_model(3, (0, 1, 2), dt))
        q = self.settings.process_accel ** 2
        g = np.block([[dt ** 4 / 4 * np.eye(3), dt ** 3 / 2 * np.eye(3)],
                      [dt ** 3 / 2 * np.eye(3), dt ** 2 * np.eye(3)]])
        self.x, self.p = kf.predict(self.x, self.p, q * g)

    def step(self, t: float, z: Optional[np.ndarray]) -> tuple:
        """Advance to time ``t`` (s) with measurement ``z`` (map frame, or None).

        Returns ``(position [3], velocity [3])``, or ``(None, None)`` before the first
        measurement and after ``max_coast_s`` without one."""
        meas = None if z is None else np.asarray(z, np.float64)
        if meas is not None and (meas.shape != (3,) or not np.all(np.isfinite(meas))):
            meas = None
        if self.x is None:
            if meas is None:
                return None, None
            r = self.settings.measurement_std ** 2
            self.x = np.concatenate([meas, np.zeros(3)])
            # unknown initial velocity: a walking person's speed range (~2 m/s)
            self.p = np.diag([r] * 3 + [4.0] * 3)
            self.t = self.t_measured = float(t)
            return self.x[:3].copy(), self.x[3:].copy()
        dt = max(float(t) - self.t, 0.0)
        self.t = float(t)
        if dt > 0:
            self._predict(dt)
        if meas is not None:
            kf = KalmanFilter(*constant_velocity_model(3, (0, 1, 2)))
            self.x, self.p = kf.update(self.x, self.p, meas, self.settings.measurement_std ** 2 * np.eye(3))
            self.t_measured = self.t
        if self.t - self.t_measured > self.settings.max_coast_s:
            return None, None
        return self.x[:3].copy(), self.x[3:].copy()
