"""Spectral clustering baselines on REGROUP's pairwise box features.

Both turn Algorithm 1's three quantities into one distance per pair, each measured in
units of its own threshold (``d = 1`` on every axis is exactly the REGROUP edge limit):

    d_ij^2 = (max(gap, 0) / beta)^2 + ((1 - ratio) / (1 - alpha))^2 + (ground / kappa)^2

- ``NCutsGroupDetector``: normalised cuts (Shi & Malik) into K clusters (K = 2 as in the
  REGROUP paper's NCuts+K), affinity ``exp(-d^2 / 2)``.
- ``SelfTuningSpectralGroupDetector``: Zelnik-Manor & Perona's local scaling
  ``exp(-d^2 / (sigma_i sigma_j))`` (sigma_i = distance to the 7th neighbour) and the
  number of clusters chosen by how well the rotated eigenvectors align with the axes
  (their cost ``J = sum Z_ij^2 / max_j Z_ij^2``). Two departures, both ours: the rotation
  comes from Yu & Shi's discretisation (alternating argmax / Procrustes) instead of
  gradient descent over Givens angles (same cost, far cheaper per frame); and since with
  the handful of people in a frame ``J`` keeps falling as C grows (C = n aligns
  perfectly), ZP's "lowest cost" rule would split everyone, so we take the smallest C
  whose ``J / n - 1`` is at most ``stsc_cost_tolerance`` (else the lowest-cost C).

Clusters of one person are not groups. A partition into >= 2 clusters means a frame of
exactly two people never yields a group with these baselines.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from edge_app.groups.detect import check_boxes, pairwise_box_features
from edge_app.groups.settings import GroupSettings


def normalised_distance(boxes: np.ndarray, image_height: float, settings: GroupSettings) -> np.ndarray:
    """N x N pair distance in units of the REGROUP thresholds (see module doc)."""
    s = settings.image
    f = pairwise_box_features(boxes, image_height, s)
    g = np.maximum(f["gap"], 0.0) / np.maximum(f["beta"], 1e-9)
    r = (1.0 - f["ratio"]) / max(1.0 - s.alpha, 1e-9)
    p = f["ground"] / max(f["kappa"], 1e-9)
    return np.sqrt(g * g + r * r + p * p)


def spectral_embedding(affinity: np.ndarray, n_clusters: int) -> np.ndarray:
    """Top ``n_clusters`` eigenvectors of ``D^-1/2 W D^-1/2``, rows scaled to unit length."""
    w = affinity.copy()
    np.fill_diagonal(w, 0.0)
    deg = w.sum(axis=1)
    inv_sqrt = 1.0 / np.sqrt(np.maximum(deg, 1e-12))
    lap = inv_sqrt[:, None] * w * inv_sqrt[None, :]
    _, vecs = np.linalg.eigh(lap)  # ascending eigenvalues
    x = vecs[:, ::-1][:, :n_clusters]
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


def discretise(x: np.ndarray, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Yu & Shi: rotation R so ``x R`` is close to a 0/1 indicator; returns (labels, x R)."""
    n, c = x.shape
    # Initial axes: the first row, then each next row most orthogonal to those chosen.
    rot = np.zeros((c, c))
    rot[:, 0] = x[0]
    acc = np.zeros(n)
    for j in range(1, c):
        acc += np.abs(x @ rot[:, j - 1])
        rot[:, j] = x[int(np.argmin(acc))]
    last = np.inf
    for _ in range(iterations):
        z = x @ rot
        labels = np.argmax(z, axis=1)
        indicator = np.zeros((n, c))
        indicator[np.arange(n), labels] = 1.0
        u, svals, vt = np.linalg.svd(x.T @ indicator)
        objective = n - svals.sum()
        rot = u @ vt
        if abs(last - objective) < 1e-9:
            break
        last = objective
    z = x @ rot
    return np.argmax(z, axis=1), z


def excess_alignment_cost(z: np.ndarray) -> float:
    """ZP's cost ``J = sum_ij Z_ij^2 / max_j Z_ij^2`` per row, minus 1 (0 = every row on one axis)."""
    m = np.max(np.abs(z), axis=1)
    return float(np.sum((z / np.maximum(m, 1e-12)[:, None]) ** 2)) / z.shape[0] - 1.0


def clusters_to_groups(labels: np.ndarray) -> list[np.ndarray]:
    groups = [np.flatnonzero(labels == c) for c in np.unique(labels)]
    groups = [g for g in groups if g.size >= 2]
    groups.sort(key=lambda g: int(g[0]))
    return groups


class NCutsGroupDetector:
    """Normalised cuts into ``spectral.ncuts_k`` clusters per frame."""

    def __init__(self, settings: GroupSettings):
        self.settings = settings

    def detect(self, boxes: np.ndarray, image_size: Sequence[int],
               xyz: Optional[np.ndarray] = None,
               velocities: Optional[np.ndarray] = None) -> list[np.ndarray]:
        b = check_boxes(boxes)
        n = b.shape[0]
        k = min(self.settings.spectral.ncuts_k, n)
        if n < 3:  # two clusters of <= 2 people hold no group of >= 2
            return []
        d = normalised_distance(b, image_size[1], self.settings)
        x = spectral_embedding(np.exp(-0.5 * d * d), k)
        labels, _ = discretise(x, self.settings.spectral.discretisation_iterations)
        return clusters_to_groups(labels)


class SelfTuningSpectralGroupDetector:
    """Self-tuning spectral clustering (Zelnik-Manor & Perona 2004)."""

    def __init__(self, settings: GroupSettings):
        self.settings = settings

    def detect(self, boxes: np.ndarray, image_size: Sequence[int],
               xyz: Optional[np.ndarray] = None,
               velocities: Optional[np.ndarray] = None) -> list[np.ndarray]:
        s = self.settings.spectral
        b = check_boxes(boxes)
        n = b.shape[0]
        if n < 3:
            return []
        d = normalised_distance(b, image_size[1], self.settings)
        kth = min(s.stsc_neighbour, n - 1)
        sigma = np.maximum(np.sort(d, axis=1)[:, kth], 1e-6)  # column 0 is the point itself
        affinity = np.exp(-(d * d) / (sigma[:, None] * sigma[None, :]))
        c_max = max(2, min(s.stsc_max_clusters, n - 1))
        x_all = spectral_embedding(affinity, c_max)
        best_cost, best_labels = np.inf, None
        for c in range(2, c_max + 1):
            x = x_all[:, :c] / np.maximum(np.linalg.norm(x_all[:, :c], axis=1, keepdims=True), 1e-12)
            labels, z = discretise(x, s.discretisation_iterations)
            cost = excess_alignment_cost(z)
            if cost < best_cost:
                best_cost, best_labels = cost, labels
            if cost <= s.stsc_cost_tolerance:  # the smallest C that aligns well enough
                break
        return clusters_to_groups(best_labels)
