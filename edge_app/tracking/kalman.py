"""One linear Kalman filter (numpy), batched over tracks, generic over the state size.

A state is ``mean [..., n]`` with covariance ``cov [..., n, n]``; leading dimensions are
tracks, so one call predicts or updates every track at once. Process noise ``Q`` and
measurement noise ``R`` are passed per call (``[n, n]`` shared or ``[..., n, n]`` per track)
because the box trackers scale them with each box's height.
"""
from __future__ import annotations

import numpy as np


def constant_velocity_model(n_measured: int, velocity_of: tuple, dt: float = 1.0):
    """``(F, H)`` of a constant-velocity model.

    The state is the ``n_measured`` measured quantities followed by one velocity for each
    index in ``velocity_of`` (e.g. SORT: ``[u v s r | u' v' s']`` is ``(4, (0, 1, 2))``).
    """
    n = n_measured + len(velocity_of)
    F = np.eye(n)
    for k, i in enumerate(velocity_of):
        F[i, n_measured + k] = dt
    H = np.eye(n_measured, n)
    return F, H


class KalmanFilter:
    """``x' = F x + w, w ~ N(0, Q)``; ``z = H x + v, v ~ N(0, R)``."""

    def __init__(self, F: np.ndarray, H: np.ndarray):
        self.F = np.asarray(F, dtype=np.float64)
        self.H = np.asarray(H, dtype=np.float64)

    @property
    def state_size(self) -> int:
        return self.F.shape[0]

    def predict(self, mean, cov, Q):
        """One step ahead: returns ``(mean, cov)``."""
        F = self.F
        return mean @ F.T, F @ cov @ F.T + Q

    def project(self, mean, cov, R, H=None):
        """Measurement-space ``(mean, cov)`` (``H`` defaults to the model's; pass a row subset
        of it to use part of the measurement)."""
        H = self.H if H is None else H
        return mean @ H.T, H @ cov @ H.T + R

    def update(self, mean, cov, z, R, H=None):
        """Correct ``(mean, cov)`` with measurements ``z [..., m]``: returns ``(mean, cov)``."""
        H = self.H if H is None else H
        z_mean, S = self.project(mean, cov, R, H)
        PHt = cov @ H.T                                   # [..., n, m]
        # K = P H^T S^-1; S is symmetric, so solve S K^T = H P.
        K = np.swapaxes(np.linalg.solve(S, np.swapaxes(PHt, -1, -2)), -1, -2)
        innovation = z - z_mean
        new_mean = mean + (K @ innovation[..., None])[..., 0]
        new_cov = cov - K @ S @ np.swapaxes(K, -1, -2)
        return new_mean, new_cov

    def mahalanobis_sq(self, mean, cov, z, R, H=None):
        """Squared Mahalanobis distance of each of ``z [K, m]`` to each track.

        ``mean [M, n]``, ``cov [M, n, n]`` -> ``[M, K]``.
        """
        H = self.H if H is None else H
        z_mean, S = self.project(mean, cov, R, H)         # [M, m], [M, m, m]
        d = z[None, :, :] - z_mean[:, None, :]            # [M, K, m]
        L = np.linalg.cholesky(S)                         # [M, m, m]
        # Solve L y = d for every (track, measurement); |y|^2 is the distance.
        y = np.linalg.solve(L[:, None, :, :], d[..., None])[..., 0]
        return np.sum(y * y, axis=-1)
