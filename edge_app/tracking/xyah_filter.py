"""DeepSORT's box motion model on ``[cx cy a h | cx' cy' a' h']`` (also used by ByteTrack).

Noise scales with each box's height through two weights (settings); the aspect ratio gets
fixed small noise, as in DeepSORT's published filter.
"""
from __future__ import annotations

import numpy as np

from edge_app.tracking.kalman import KalmanFilter, constant_velocity_model

# DeepSORT's fixed aspect-ratio noise (std): measurement, position process, velocity process.
ASPECT_MEASUREMENT_STD = 1e-1
ASPECT_PROCESS_STD = 1e-2
ASPECT_VELOCITY_STD = 1e-5
# DeepSORT's initial std as multiples of the weights (positions 2x, velocities 10x; aspect
# ratio starts with its process std).
INIT_POSITION_FACTOR = 2.0
INIT_VELOCITY_FACTOR = 10.0


class XyahFilter:
    """Batched Kalman filter with DeepSORT's height-scaled noise."""

    def __init__(self, std_weight_position: float, std_weight_velocity: float):
        self.kf = KalmanFilter(*constant_velocity_model(4, (0, 1, 2, 3)))
        self.wp = std_weight_position
        self.wv = std_weight_velocity

    @staticmethod
    def _diag(std: np.ndarray) -> np.ndarray:
        """``[M, k]`` standard deviations -> ``[M, k, k]`` diagonal covariances."""
        out = np.zeros(std.shape + (std.shape[-1],))
        idx = np.arange(std.shape[-1])
        out[..., idx, idx] = std * std
        return out

    def _std(self, h, pos_w, vel_w, a_pos, a_vel):
        one = np.ones_like(h)
        return np.stack([pos_w * h, pos_w * h, a_pos * one, pos_w * h,
                         vel_w * h, vel_w * h, a_vel * one, vel_w * h], axis=-1)

    def initiate(self, z: np.ndarray):
        """New tracks from measurements ``z [M, 4]`` -> ``(mean [M, 8], cov [M, 8, 8])``."""
        mean = np.concatenate([z, np.zeros_like(z)], axis=1)
        std = self._std(z[:, 3], INIT_POSITION_FACTOR * self.wp, INIT_VELOCITY_FACTOR * self.wv,
                        ASPECT_PROCESS_STD, ASPECT_VELOCITY_STD)
        return mean, self._diag(std)

    def predict(self, mean, cov):
        Q = self._diag(self._std(mean[:, 3], self.wp, self.wv, ASPECT_PROCESS_STD, ASPECT_VELOCITY_STD))
        return self.kf.predict(mean, cov, Q)

    def measurement_noise(self, mean, scale=None):
        """``R [M, 4, 4]``; ``scale [M]`` multiplies each track's covariance (NSA: ``1 - score``)."""
        h = mean[:, 3]
        one = np.ones_like(h)
        std = np.stack([self.wp * h, self.wp * h, ASPECT_MEASUREMENT_STD * one, self.wp * h], axis=-1)
        R = self._diag(std)
        return R if scale is None else R * np.asarray(scale, dtype=np.float64)[:, None, None]

    def update(self, mean, cov, z, scale=None):
        return self.kf.update(mean, cov, z, self.measurement_noise(mean, scale))

    def mahalanobis_sq(self, mean, cov, z):
        """``[M, K]`` squared Mahalanobis distance of boxes ``z [K, 4]`` (xyah) to each track."""
        return self.kf.mahalanobis_sq(mean, cov, z, self.measurement_noise(mean))
