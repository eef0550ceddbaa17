"""OC-SORT's observation-centric levers (Cao et al. 2023, "Observation-Centric SORT"),
written here for the ``[cx cy a h]`` filter of :mod:`xyah_filter`.

- **ORU** (observation-centric re-update): while a track is lost its filter runs on
  predictions alone and its velocity drifts. When it is matched again after a gap of
  ``g`` frames, the state saved at its last observation is restored and the filter is run
  again over ``g`` steps on a virtual trajectory, the straight line from the last observed
  box to the new one (the last step is the real detection).
- **OCM** (observation-centric momentum): a track's direction of motion from its own
  observations (the one about ``delta`` frames before the last, to the last) against the
  direction from that same earlier observation to each detection; the consistency
  ``(pi/2 - angle) / pi`` in [-0.5, 0.5] is added to the association's similarity, weighted
  by the detection's score (as OC-SORT does).

Each track keeps a :class:`Observations` (on its record): no image data, a few floats.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

CENTRES_KEPT = 32   # observation centres kept per track (OCM looks at most this far back)


@dataclass
class Observations:
    """A track's last observation and the filter state right after it."""

    z: np.ndarray            # [4] xyah of the last matched detection
    mean: np.ndarray         # [8] state after that update
    cov: np.ndarray          # [8, 8]
    frame: int               # frame count of that observation
    centres: deque = field(default_factory=lambda: deque(maxlen=CENTRES_KEPT))  # (frame, cx, cy)

    def observe(self, frame: int, z: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> None:
        self.z, self.mean, self.cov, self.frame = z.copy(), mean.copy(), cov.copy(), frame
        self.centres.append((frame, float(z[0]), float(z[1])))


def first_observation(frame: int, z: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> Observations:
    obs = Observations(z.copy(), mean.copy(), cov.copy(), frame)
    obs.centres.append((frame, float(z[0]), float(z[1])))
    return obs


def reupdate(filt, obs: Observations, gap: int, z: np.ndarray, scale: float | None = None):
    """ORU: ``(mean [8], cov [8, 8])`` after re-running ``filt`` (an XyahFilter) from the
    state at ``obs`` over ``gap`` steps of the line from ``obs.z`` to ``z``; ``scale``
    (NSA) applies to the real detection's noise only."""
    mean, cov = obs.mean[None].copy(), obs.cov[None].copy()
    for k in range(1, gap + 1):
        mean, cov = filt.predict(mean, cov)
        zk = obs.z + (z - obs.z) * (k / gap)
        s = None if (k < gap or scale is None) else np.array([scale])
        mean, cov = filt.update(mean, cov, zk[None], s)
    return mean[0], cov[0]


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-6)


def _reference(obs: Observations, delta: int):
    """The oldest kept centre at most ``delta`` frames before the last observation, or None
    when the track has only its last one."""
    for f, cx, cy in obs.centres:
        if obs.frame - delta <= f < obs.frame:
            return np.array([cx, cy])
    return None


def direction_consistency(observations: list, centres: np.ndarray, delta: int) -> np.ndarray:
    """OCM term ``[T, D]`` in [-0.5, 0.5] of tracks (their :class:`Observations`) and
    detection centres ``[D, 2]``; 0 for a track with no earlier observation to take a
    direction from (or no movement)."""
    out = np.zeros((len(observations), len(centres)))
    for i, obs in enumerate(observations):
        ref = None if obs is None else _reference(obs, delta)
        if ref is None:
            continue
        motion = obs.z[:2] - ref
        if np.linalg.norm(motion) < 1e-6:
            continue
        cos = _unit(centres - ref[None]) @ _unit(motion)
        out[i] = (np.pi / 2 - np.arccos(np.clip(cos, -1.0, 1.0))) / np.pi
    return out
