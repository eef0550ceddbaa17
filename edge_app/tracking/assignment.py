"""Association helpers: IoU matrix, chi-square gates, and the two assignment rules of the
reference trackers (SORT's assign-then-gate; DeepSORT/ByteTrack's cost-limited matching)."""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

EMPTY_MATCHES = np.zeros((0, 2), dtype=np.intp)


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box in ``a [N, 4]`` with every box in ``b [M, 4]`` (x1 y1 x2 y2) -> ``[N, M]``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    ix1 = np.maximum(a[:, None, 0], b[None, :, 0])
    iy1 = np.maximum(a[:, None, 1], b[None, :, 1])
    ix2 = np.minimum(a[:, None, 2], b[None, :, 2])
    iy2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(ix2 - ix1, 0.0, None) * np.clip(iy2 - iy1, 0.0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def height_iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Overlap of the vertical extents over their union (Hybrid-SORT's height IoU) of every
    box in ``a [N, 4]`` with every box in ``b [M, 4]`` -> ``[N, M]``. Two people at different
    depths differ in height and foot row even where their boxes overlap."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    inter = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0.0, None)
    union = np.maximum(a[:, None, 3], b[None, :, 3]) - np.minimum(a[:, None, 1], b[None, :, 1])
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


@lru_cache(maxsize=None)
def chi2_gate(dof: int, probability: float) -> float:
    """Squared-Mahalanobis gate: the ``probability`` quantile of chi-square with ``dof``."""
    return float(chi2.ppf(probability, dof))


def _result(rows, cols, n_rows, n_cols):
    free_rows = np.ones(n_rows, dtype=bool)
    free_rows[rows] = False
    free_cols = np.ones(n_cols, dtype=bool)
    free_cols[cols] = False
    matches = np.empty((len(rows), 2), dtype=np.intp)
    matches[:, 0], matches[:, 1] = rows, cols
    return matches, np.flatnonzero(free_rows), np.flatnonzero(free_cols)


def linear_assignment(cost: np.ndarray, max_cost: float, feasible: np.ndarray | None = None):
    """Minimum-cost matching in which an unmatched row or column costs ``max_cost / 2``.

    A pair is used only when its cost is at most ``max_cost`` (and it is ``feasible``) and no
    cheaper matching leaves it out: a good match is never traded for two poor ones. This is
    lapjv's ``cost_limit`` as ByteTrack, OC-SORT and BoT-SORT call it, and DeepSORT's
    ``min_cost_matching`` (gated pairs priced just above ``max_distance``).
    Returns ``(matches [K, 2] (row, col), unmatched_rows, unmatched_cols)``.
    """
    cost = np.asarray(cost, dtype=np.float64)
    n_rows, n_cols = cost.shape
    if n_rows == 0 or n_cols == 0:
        return EMPTY_MATCHES, np.arange(n_rows), np.arange(n_cols)
    ok = np.isfinite(cost) & (cost <= max_cost)
    if feasible is not None:
        ok &= feasible
    # Pricing a refused pair at max_cost (+ a hair) equals leaving its row and column open
    # at max_cost / 2 each, up to a constant: the optimum is lapjv's with cost_limit.
    priced = np.where(ok, cost, max_cost + 1e-5 * (1.0 + abs(max_cost)))
    rows, cols = linear_sum_assignment(priced)
    keep = ok[rows, cols]
    return _result(rows[keep], cols[keep], n_rows, n_cols)


def assign_then_gate(cost: np.ndarray, allowed: np.ndarray):
    """SORT's association: the minimum-cost matching over all pairs, then the pairs that
    are not ``allowed`` (below the IoU threshold, outside a gate) are dropped, leaving both
    sides unmatched. Non-finite costs are never chosen. Same return as
    :func:`linear_assignment`."""
    cost = np.asarray(cost, dtype=np.float64)
    n_rows, n_cols = cost.shape
    if n_rows == 0 or n_cols == 0:
        return EMPTY_MATCHES, np.arange(n_rows), np.arange(n_cols)
    finite = np.isfinite(cost)
    if not finite.any():
        return EMPTY_MATCHES, np.arange(n_rows), np.arange(n_cols)
    top = cost[finite]
    big = (top.max() - top.min() + 1.0) * (min(n_rows, n_cols) + 1) + abs(top.max())
    rows, cols = linear_sum_assignment(np.where(finite, cost, big))
    keep = finite[rows, cols] & allowed[rows, cols]
    return _result(rows[keep], cols[keep], n_rows, n_cols)
