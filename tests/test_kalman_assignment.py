"""Kalman filter, IoU, chi-square gates and gated assignment."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from edge_app.tracking.assignment import assign_then_gate, chi2_gate, iou_matrix, linear_assignment
from edge_app.tracking.boxes import uvsr_to_xyxy, xyah_to_xyxy, xyxy_to_uvsr, xyxy_to_xyah
from edge_app.tracking.kalman import KalmanFilter, constant_velocity_model


def test_constant_velocity_model_layout():
    F, H = constant_velocity_model(6, (0, 1, 2, 4, 5))  # depth_sort's 11-D state
    assert F.shape == (11, 11) and H.shape == (6, 11)
    x = np.arange(11.0)
    nxt = F @ x
    np.testing.assert_array_equal(nxt[[0, 1, 2, 4, 5]], x[[0, 1, 2, 4, 5]] + x[6:])
    assert nxt[3] == x[3]  # r has no velocity
    np.testing.assert_array_equal(H @ x, x[:6])


def test_scalar_update_matches_closed_form():
    kf = KalmanFilter(np.eye(1), np.eye(1))
    m, P = kf.update(np.zeros((1, 1)), np.eye(1)[None], np.array([[1.0]]), np.eye(1)[None] * 3.0)
    # gain P / (P + R) = 1/4
    assert m[0, 0] == pytest.approx(0.25) and P[0, 0, 0] == pytest.approx(0.75)


def test_batched_update_equals_textbook_formula_per_track():
    rng = np.random.default_rng(0)
    F, H = constant_velocity_model(4, (0, 1, 2, 3))
    kf = KalmanFilter(F, H)
    M = 5
    mean = rng.normal(size=(M, 8))
    A = rng.normal(size=(M, 8, 8))
    cov = A @ A.transpose(0, 2, 1) + np.eye(8)
    Q = np.diag(rng.uniform(0.1, 1, 8))
    R = np.diag(rng.uniform(0.1, 1, 4))
    z = rng.normal(size=(M, 4))
    pm, pc = kf.predict(mean, cov, Q)
    um, uc = kf.update(pm, pc, z, R)
    for i in range(M):
        m_i = F @ mean[i]
        P_i = F @ cov[i] @ F.T + Q
        K = P_i @ H.T @ np.linalg.inv(H @ P_i @ H.T + R)
        np.testing.assert_allclose(um[i], m_i + K @ (z[i] - H @ m_i), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(uc[i], (np.eye(8) - K @ H) @ P_i, rtol=1e-7, atol=1e-9)


def test_filter_recovers_constant_velocity():
    rng = np.random.default_rng(1)
    kf = KalmanFilter(*constant_velocity_model(1, (0,)))
    m, P = np.zeros((1, 2)), np.diag([10.0, 100.0])[None]
    Q, R = np.diag([1e-3, 1e-4]), np.array([[1.0]])
    for t in range(60):
        m, P = kf.predict(m, P, Q)
        m, P = kf.update(m, P, np.array([[3.0 * t + rng.normal()]]), R)
    assert m[0, 1] == pytest.approx(3.0, abs=0.1)


def test_partial_measurement_uses_given_rows():
    kf = KalmanFilter(*constant_velocity_model(2, (0, 1)))
    m, P = np.zeros((1, 4)), np.eye(4)[None]
    m2, _ = kf.update(m, P, np.array([[2.0]]), np.eye(1), H=kf.H[1:2])
    assert m2[0, 0] == 0.0 and m2[0, 1] > 0.0


def test_mahalanobis_matches_explicit_inverse():
    rng = np.random.default_rng(2)
    kf = KalmanFilter(*constant_velocity_model(2, (0, 1)))
    mean = rng.normal(size=(3, 4))
    A = rng.normal(size=(3, 4, 4))
    cov = A @ A.transpose(0, 2, 1) + np.eye(4)
    R = np.eye(2) * 0.5
    z = rng.normal(size=(7, 2))
    d2 = kf.mahalanobis_sq(mean, cov, z, R)
    assert d2.shape == (3, 7)
    for i in range(3):
        S = kf.H @ cov[i] @ kf.H.T + R
        for k in range(7):
            d = z[k] - kf.H @ mean[i]
            assert d2[i, k] == pytest.approx(d @ np.linalg.inv(S) @ d)


def test_chi2_gates_are_the_published_values():
    assert chi2_gate(4, 0.95) == pytest.approx(9.4877, abs=1e-4)  # DeepSORT / REGROUP
    assert chi2_gate(2, 0.95) == pytest.approx(5.9915, abs=1e-4)  # OCBP depth gate


def test_iou_matrix_values_and_against_trackeval():
    from trackeval.datasets._base_dataset import _BaseDataset
    a = np.array([[0, 0, 10, 10], [5, 5, 15, 15], [100, 100, 110, 120]], float)
    b = np.array([[0, 0, 10, 10], [0, 0, 5, 10]], float)
    iou = iou_matrix(a, b)
    np.testing.assert_allclose(iou[:, 0], [1.0, 25 / 175, 0.0])
    np.testing.assert_allclose(iou[0, 1], 0.5)
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 100, size=(20, 2))
    q = rng.uniform(0, 100, size=(15, 2))
    A = np.c_[p, p + rng.uniform(1, 50, size=(20, 2))]
    B = np.c_[q, q + rng.uniform(1, 50, size=(15, 2))]
    ref = _BaseDataset._calculate_box_ious(A, B, box_format="x0y0x1y1")
    np.testing.assert_allclose(iou_matrix(A, B), ref, atol=1e-12)
    assert iou_matrix(A[:0], B).shape == (0, 15)


def test_box_conversions_round_trip():
    b = np.array([[10.0, 20.0, 70.0, 200.0], [0.5, 1.0, 3.5, 9.0]])
    np.testing.assert_allclose(uvsr_to_xyxy(xyxy_to_uvsr(b)), b)
    np.testing.assert_allclose(xyah_to_xyxy(xyxy_to_xyah(b)), b)
    assert np.isnan(uvsr_to_xyxy(np.array([0.0, 0.0, -1.0, 1.0]))).all()


def matchings(n, m):
    """Every partial matching of n rows and m columns, as lists of (row, col)."""
    for k in range(min(n, m) + 1):
        for rows in itertools.combinations(range(n), k):
            for cols in itertools.permutations(range(m), k):
                yield list(zip(rows, cols))


def brute_force_limited(cost, ok, max_cost):
    """Least matched cost + max_cost / 2 per unmatched row and column (lapjv's cost_limit)."""
    n, m = cost.shape
    return min(sum(cost[i, j] for i, j in p) + (n + m - 2 * len(p)) * max_cost / 2
               for p in matchings(n, m) if all(ok[i, j] for i, j in p))


@pytest.mark.parametrize("seed", range(12))
def test_linear_assignment_is_lapjv_cost_limit(seed):
    rng = np.random.default_rng(seed)
    n, m = rng.integers(1, 5, size=2)
    cost = rng.uniform(-1, 1, size=(n, m))
    max_cost = 0.2
    feasible = rng.random((n, m)) > 0.3
    matches, ur, uc = linear_assignment(cost, max_cost=max_cost, feasible=feasible)
    ok = feasible & (cost <= max_cost)
    got = sum(cost[i, j] for i, j in matches) + (n + m - 2 * len(matches)) * max_cost / 2
    assert got == pytest.approx(brute_force_limited(cost, ok, max_cost))
    assert all(ok[i, j] for i, j in matches)
    assert sorted(np.r_[matches[:, 0], ur]) == list(range(n))
    assert sorted(np.r_[matches[:, 1], uc]) == list(range(m))


def test_linear_assignment_keeps_a_good_match_over_two_poor_ones():
    """Max-cardinality would pair (0, 1) and (1, 0) at 0.7 each; with the cost limit the
    0.1 pair wins and the others stay unmatched (ByteTrack/DeepSORT behaviour)."""
    cost = np.array([[0.1, 0.7], [0.7, np.inf]])
    m, ur, uc = linear_assignment(cost, max_cost=0.8)
    assert [tuple(p) for p in m] == [(0, 0)] and list(ur) == [1] and list(uc) == [1]


def test_assign_then_gate_is_sorts_rule():
    """SORT: the best matching over every pair, then pairs under the threshold dropped. Here
    the best overall pairs row 0 with column 1 (IoU 0.25, dropped) so that row 1 gets
    column 0: row 0 ends unmatched although its IoU 0.35 with column 0 passes."""
    iou = np.array([[0.35, 0.25], [0.9, 0.0]])
    m, ur, uc = assign_then_gate(-iou, iou >= 0.3)
    assert [tuple(p) for p in m] == [(1, 0)] and list(ur) == [0] and list(uc) == [1]
    m, ur, uc = assign_then_gate(np.array([[np.inf, -0.5]]), np.array([[True, True]]))
    assert [tuple(p) for p in m] == [(0, 1)]
    m, ur, uc = assign_then_gate(np.zeros((0, 2)), np.zeros((0, 2), bool))
    assert m.shape == (0, 2) and list(uc) == [0, 1]


def test_linear_assignment_edge_cases():
    m, ur, uc = linear_assignment(np.zeros((0, 3)), max_cost=1.0)
    assert m.shape == (0, 2) and len(ur) == 0 and list(uc) == [0, 1, 2]
    m, ur, uc = linear_assignment(np.array([[np.inf, 0.5]]), max_cost=0.4)
    assert len(m) == 0 and list(ur) == [0] and list(uc) == [0, 1]
    m, _, _ = linear_assignment(np.array([[0.1, 0.0], [-5.0, np.inf]]), max_cost=1.0)
    assert sorted(map(tuple, m)) == [(0, 1), (1, 0)]
