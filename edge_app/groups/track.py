"""Group tracking: a Kalman filter on each group's union box plus DeepSORT-style matching.

State ``[x, y, a, h, x', y', a', h']`` (box centre, aspect w/h, height, velocities),
constant velocity, one step per frame. Association cost
``c = (1 - lambda) m + lambda a`` with ``m`` the squared Mahalanobis distance of the
group box (gated at ``chi2.ppf(0.95, 4)``) and ``a`` the smallest cosine distance of the
group descriptor to the track's gallery (gated at tau2); Hungarian assignment
(``scipy.optimize.linear_sum_assignment``) inside a matching cascade by time since the
last update. Before the cascade (our addition, ``track.member_matching``), groups that
share most members with a track take that track: ids then survive a member joining or
leaving even when the union box jumps.

When a descriptor is missing on either side the appearance term counts as tau2 (the worst
admissible value), so such a pair never beats an equally close pair whose appearance
agrees, and motion alone decides among pairs without appearance.
"""
from __future__ import annotations

from collections import deque
from typing import Optional, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from edge_app.groups.settings import GroupSettings, GroupTrackSettings
from edge_app.tracking.boxes import xyah_to_xyxy, xyxy_to_xyah
from edge_app.tracking.xyah_filter import XyahFilter
from edge_app.types import Group, Track

_INFEASIBLE = 1e9
_MIN_BOX_HEIGHT_PX = 1.0  # the noise scales with h: a degenerate box must not zero it


def box_to_xyah(box: np.ndarray) -> np.ndarray:
    b = np.asarray(box, np.float64).copy()
    b[3] = max(b[3], b[1] + _MIN_BOX_HEIGHT_PX)
    return xyxy_to_xyah(b)


def xyah_to_box(m: np.ndarray) -> np.ndarray:
    return xyah_to_xyxy(np.asarray(m[:4], np.float64))


class BoxKalmanFilter:
    """One group's box on the person trackers' filter (DeepSORT's height-scaled noise).

    A thin per-track adapter: the shared filter is batched, a group track holds one state.
    """

    def __init__(self, s: GroupTrackSettings):
        self.kf = XyahFilter(s.std_weight_position, s.std_weight_velocity)

    def initiate(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean, cov = self.kf.initiate(np.asarray(z, np.float64)[None])
        return mean[0], cov[0]

    def predict(self, mean, cov):
        m, c = self.kf.predict(mean[None], cov[None])
        return m[0], c[0]

    def update(self, mean, cov, z):
        m, c = self.kf.update(mean[None], cov[None], np.asarray(z, np.float64)[None])
        return m[0], c[0]

    def squared_mahalanobis(self, mean, cov, zs: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distance of each row of ``zs`` [M, 4] to the projected state."""
        return self.kf.mahalanobis_sq(mean[None], cov[None], np.asarray(zs, np.float64))[0]


class GroupTrack:
    """One tracked group: filter state, gallery of group descriptors, membership."""

    def __init__(self, track_id: int, mean, cov, members, descriptor, budget: int):
        self.id = track_id
        self.mean, self.cov = mean, cov
        self.members = set(members)
        self.gallery: deque = deque(maxlen=budget)
        if descriptor is not None:
            self.gallery.append(descriptor)
        self.hits = 1
        self.age = 1
        self.time_since_update = 0
        self.confirmed = False
        self.box = xyah_to_box(mean)


class GroupTracker:
    """Tracks groups of person tracks; ``update`` once per frame."""

    def __init__(self, settings: GroupSettings):
        self.settings = settings
        self.s = settings.track
        self.kf = BoxKalmanFilter(self.s)
        self.gate = float(chi2.ppf(self.s.gate_probability, self.s.gate_dof))
        self.tracks: list[GroupTrack] = []
        self._next_id = 1

    def update(self, groups: Sequence[Sequence[int]], tracks: Sequence[Track]) -> list[Group]:
        """Associate this frame's groups (lists of person track ids) with group tracks.

        Returns the confirmed group tracks matched this frame, each with the union box and
        the members of the group it matched.
        """
        by_id = {int(t.id): t for t in tracks}
        dets = []
        for gi, members in enumerate(groups):
            members = [int(m) for m in members]
            missing = [m for m in members if m not in by_id]
            if missing:
                raise ValueError(f"GroupTracker.update: group {gi} names person track ids "
                                 f"{missing} that are not in this frame's tracks")
            boxes = np.array([np.asarray(by_id[m].box, dtype=np.float64) for m in members])
            box = np.r_[boxes[:, :2].min(axis=0), boxes[:, 2:].max(axis=0)]
            dets.append((members, box, box_to_xyah(box), _group_descriptor(by_id, members)))

        for t in self.tracks:
            t.mean, t.cov = self.kf.predict(t.mean, t.cov)
            t.age += 1
            t.time_since_update += 1

        matches, unmatched = self._associate(dets)
        for ti, di in matches:
            self._update_track(self.tracks[ti], dets[di])
        for di in unmatched:
            self._start_track(dets[di])
        self.tracks = [t for t in self.tracks if self._alive(t)]

        out = []
        for t in self.tracks:
            if t.confirmed and t.time_since_update == 0:
                out.append(Group(id=t.id, box=t.box.copy(), members=sorted(t.members)))
        return out

    # ------------------------------------------------------------------ internals
    def _alive(self, t: GroupTrack) -> bool:
        if not t.confirmed:
            return t.time_since_update == 0  # a tentative track dies at its first miss
        return t.time_since_update <= self.s.max_age

    def _update_track(self, t: GroupTrack, det):
        members, box, z, desc = det
        t.mean, t.cov = self.kf.update(t.mean, t.cov, z)
        t.members = set(members)
        t.box = box
        if desc is not None:
            t.gallery.append(desc)
        t.hits += 1
        t.time_since_update = 0
        if not t.confirmed and t.hits >= self.s.n_init:
            t.confirmed = True

    def _start_track(self, det):
        members, box, z, desc = det
        mean, cov = self.kf.initiate(z)
        t = GroupTrack(self._next_id, mean, cov, members, desc, self.s.gallery_budget)
        t.box = box
        if self.s.n_init <= 1:
            t.confirmed = True
        self._next_id += 1
        self.tracks.append(t)

    def _associate(self, dets) -> tuple[list, list]:
        free_dets = list(range(len(dets)))
        free_tracks = list(range(len(self.tracks)))
        matches: list = []
        if self.s.member_matching and dets and self.tracks:
            m = self._solve(free_tracks, free_dets, self._member_cost, 1.0 - self.s.min_member_overlap, dets)
            matches += m
            free_tracks = [i for i in free_tracks if i not in {a for a, _ in m}]
            free_dets = [j for j in free_dets if j not in {b for _, b in m}]
        confirmed = [i for i in free_tracks if self.tracks[i].confirmed]
        for level in sorted({self.tracks[i].time_since_update for i in confirmed}):
            if not free_dets:
                break
            level_tracks = [i for i in confirmed if self.tracks[i].time_since_update == level]
            m = self._solve(level_tracks, free_dets, self._motion_appearance_cost, None, dets)
            matches += m
            free_dets = [j for j in free_dets if j not in {b for _, b in m}]
        tentative = [i for i in free_tracks if not self.tracks[i].confirmed]
        if tentative and free_dets:
            m = self._solve(tentative, free_dets, self._motion_appearance_cost, None, dets)
            matches += m
            free_dets = [j for j in free_dets if j not in {b for _, b in m}]
        return matches, free_dets

    def _solve(self, track_idx, det_idx, cost_fn, max_cost, dets) -> list:
        if not track_idx or not det_idx:
            return []
        cost = cost_fn(track_idx, det_idx, dets)
        if max_cost is not None:
            cost = np.where(cost <= max_cost, cost, np.inf)
        finite = np.isfinite(cost)
        if not finite.any():
            return []
        rows, cols = linear_sum_assignment(np.where(finite, cost, _INFEASIBLE))
        return [(track_idx[r], det_idx[c]) for r, c in zip(rows, cols) if finite[r, c]]

    def _member_cost(self, track_idx, det_idx, dets) -> np.ndarray:
        cost = np.ones((len(track_idx), len(det_idx)))
        for r, ti in enumerate(track_idx):
            tm = self.tracks[ti].members
            for c, di in enumerate(det_idx):
                dm = set(dets[di][0])
                cost[r, c] = 1.0 - len(tm & dm) / len(tm | dm)
        return cost

    def _motion_appearance_cost(self, track_idx, det_idx, dets) -> np.ndarray:
        lam, tau = self.s.appearance_weight, self.s.max_cosine_distance
        zs = np.array([dets[j][2] for j in det_idx])
        descs = [dets[j][3] for j in det_idx]
        cost = np.empty((len(track_idx), len(det_idx)))
        for r, ti in enumerate(track_idx):
            t = self.tracks[ti]
            m = self.kf.squared_mahalanobis(t.mean, t.cov, zs)
            a = np.full(len(det_idx), tau)
            if t.gallery:
                gallery = np.asarray(t.gallery)
                for c, d in enumerate(descs):
                    if d is not None:
                        a[c] = float(np.min(1.0 - gallery @ d))
            row = (1.0 - lam) * m + lam * a
            row[(m > self.gate) | (a > tau)] = np.inf
            cost[r] = row
        return cost


def _group_descriptor(by_id: dict, members: list) -> Optional[np.ndarray]:
    """L2-normalised sum of the members' descriptors (those that have one), or None."""
    embs = [np.asarray(by_id[m].embedding, dtype=np.float64) for m in members
            if by_id[m].embedding is not None]
    if not embs:
        return None
    total = np.sum([e / max(np.linalg.norm(e), 1e-12) for e in embs], axis=0)
    norm = np.linalg.norm(total)
    return None if norm < 1e-12 else total / norm
