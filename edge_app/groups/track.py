"""Group tracking: a Kalman filter on each group's union box, appearance first, then motion.

State ``[x, y, a, h, x', y', a', h']`` (box centre, aspect w/h, height, their rates per
second), constant velocity over the frame clock's period. DeepSORT's height-scaled noise
weights are per frame of ``noise_period_s`` (the paper's 20 fps) and scale to the period
(random walks: variances grow with elapsed time), so a second of coasting is as uncertain
at 5 Hz as at 20 fps. A_max is seconds, counted in the fewest whole frames that last that
long at the current rate, and so is n_init, with a floor: the paper's 3 consecutive
detections show that a group persisted, and one detection shows no persistence at all, so
a track is never confirmed at its first detection unless n_init is a single paper frame
(``confirmation_hits``: 3 at 20 fps, 2 at 5 Hz and at 2.5 Hz, where 0.15 s is one frame).

Association (REGROUP Eq. 2/7/9 read as written, DeepSORT's order):

0. crowded frames: a group kept under a group-track id (``crowd.py``) takes that track;
1. (ours, ``track.member_matching``) groups that share most members with a track;
2. appearance: matching cascade over confirmed tracks by time since update; cost = the
   group descriptor's smallest cosine distance to the track's gallery (Eq. 9), admitted
   within tau2 and the chi-square Mahalanobis gate on the union box;
3. motion: the rest (confirmed by time since update, then tentative) by the squared
   Mahalanobis distance, gated; with ``track.motion_needs_member`` (ours, off by default) a
   confirmed track only continues with a group that shares a member with it.

Group descriptor (Eq. 7): the sum of this frame's member descriptors (``descriptors`` rows
of each member's ``det_index``), L2-normalised; a pair without descriptors on either side
goes to the motion stage. The stages are ``tracking.engine`` stages run by its ``cascade``
(the person trackers' engine), each DeepSORT's cost-limited matching.
"""
from __future__ import annotations

from collections import deque
from typing import Optional, Sequence

import numpy as np

from edge_app.groups.settings import PAPER_FPS, GroupSettings, GroupTrackSettings
from edge_app.tracking.assignment import chi2_gate
from edge_app.tracking.engine import Rule, Stage, cascade
from edge_app.tracking.boxes import xyah_to_xyxy, xyxy_to_xyah
from edge_app.tracking.frame_clock import frames_lasting
from edge_app.tracking.xyah_filter import ASPECT_PROCESS_STD, ASPECT_VELOCITY_STD, XyahFilter
from edge_app.types import Group, Track

_MIN_BOX_HEIGHT_PX = 1.0  # the noise scales with h: a degenerate box must not zero it


def confirmation_hits(n_init_s: float, period_s: float, paper_period_s: float = 1.0 / PAPER_FPS) -> int:
    """Consecutive hits that confirm a track: the fewest whole frames of ``period_s`` that last
    ``n_init_s``, and at least 2 (a first detection and one that shows it persisted) when
    ``n_init_s`` is more than one frame of ``paper_period_s``."""
    floor = 2 if n_init_s > paper_period_s + 1e-9 else 1
    return max(floor, frames_lasting(n_init_s, period_s))


def box_to_xyah(box: np.ndarray) -> np.ndarray:
    b = np.asarray(box, np.float64).copy()
    b[3] = max(b[3], b[1] + _MIN_BOX_HEIGHT_PX)
    return xyxy_to_xyah(b)


def xyah_to_box(m: np.ndarray) -> np.ndarray:
    return xyah_to_xyxy(np.asarray(m[:4], np.float64))


class BoxKalmanFilter:
    """One group's box on DeepSORT's filter, velocities per second, noise per elapsed time."""

    def __init__(self, s: GroupTrackSettings):
        self.xyah = XyahFilter(s.std_weight_position, s.std_weight_velocity)  # update / gate
        self.wp, self.wv, self.t0 = s.std_weight_position, s.std_weight_velocity, s.noise_period_s

    def initiate(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean, cov = self.xyah.initiate(np.asarray(z, np.float64)[None])
        per_s = np.r_[np.ones(4), np.full(4, 1.0 / self.t0)]  # per-frame rates -> per second
        return mean[0], cov[0] * np.outer(per_s, per_s)

    def predict(self, mean, cov, dt: float):
        """``mean [..., 8]``, ``cov [..., 8, 8]`` (one track or a batch) ``dt`` seconds ahead."""
        F = np.eye(8)
        F[:4, 4:] = dt * np.eye(4)
        h, r = mean[..., 3], dt / self.t0
        one = np.ones_like(h)
        std = np.stack([self.wp * h, self.wp * h, ASPECT_PROCESS_STD * one, self.wp * h,
                        self.wv * h / self.t0, self.wv * h / self.t0, ASPECT_VELOCITY_STD / self.t0 * one,
                        self.wv * h / self.t0], axis=-1)
        q = std * std * r
        cov = F @ cov @ F.T
        idx = np.arange(8)
        cov[..., idx, idx] += q
        return mean @ F.T, cov

    def update(self, mean, cov, z):
        m, c = self.xyah.update(mean[None], cov[None], np.asarray(z, np.float64)[None])
        return m[0], c[0]

    def squared_mahalanobis(self, mean, cov, zs: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distance of each row of ``zs`` [M, 4] to the projected state."""
        return self.xyah.mahalanobis_sq(mean[None], cov[None], np.asarray(zs, np.float64))[0]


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
        self.gate = chi2_gate(self.s.gate_dof, self.s.gate_probability)
        self.tracks: list[GroupTrack] = []
        self._next_id = 1
        # person id -> id of the confirmed group track it was reported in this frame (the
        # crowd history: a tentative track is one unconfirmed detection, not a group yet)
        self.last_assignment: dict[int, int] = {}

    def update(self, groups: Sequence[Sequence[int]], tracks: Sequence[Track],
               kept_ids: Optional[Sequence[Optional[int]]] = None,
               descriptors: Optional[np.ndarray] = None,
               period_s: Optional[float] = None) -> list[Group]:
        """Associate this frame's groups (lists of person track ids) with group tracks.

        ``kept_ids[k]``: the group-track id the crowd rule kept group ``k`` under (or
        None); ``descriptors``: this frame's detection descriptors (rows by ``det_index``);
        ``period_s``: seconds since the previous frame. Returns the confirmed group tracks
        matched this frame, each with the union box and the members of its group.
        """
        dt = self.settings.frame_period_s if period_s is None else float(period_s)
        dets = [self._group(gi, members, {int(t.id): t for t in tracks}, descriptors)
                for gi, members in enumerate(groups)]
        if self.tracks:  # one batched step for every track
            means, covs = self.kf.predict(np.array([t.mean for t in self.tracks]),
                                          np.array([t.cov for t in self.tracks]), dt)
            for t, m, c in zip(self.tracks, means, covs):
                t.mean, t.cov = m, c
                t.age += 1
                t.time_since_update += 1
        matches, unmatched = self._associate(dets, kept_ids)
        n_init = confirmation_hits(self.s.n_init_s, dt)
        for ti, di in matches:
            self._update_track(self.tracks[ti], dets[di], n_init)
        for di in unmatched:
            self._start_track(dets[di], n_init)
        max_age = frames_lasting(self.s.max_age_s, dt)
        self.tracks = [t for t in self.tracks if self._alive(t, max_age)]
        self.last_assignment = {m: t.id for t in self.tracks if t.confirmed and t.time_since_update == 0
                                for m in t.members}
        return [Group(id=t.id, box=t.box.copy(), members=sorted(t.members))
                for t in self.tracks if t.confirmed and t.time_since_update == 0]

    # ------------------------------------------------------------------ internals
    @staticmethod
    def _group(gi: int, members, by_id: dict, descriptors):
        members = [int(m) for m in members]
        missing = [m for m in members if m not in by_id]
        if missing:
            raise ValueError(f"GroupTracker.update: group {gi} names person track ids "
                             f"{missing} that are not in this frame's tracks")
        boxes = np.array([np.asarray(by_id[m].box, dtype=np.float64) for m in members])
        box = np.r_[boxes[:, :2].min(axis=0), boxes[:, 2:].max(axis=0)]
        return members, box, box_to_xyah(box), group_descriptor([by_id[m] for m in members], descriptors)

    @staticmethod
    def _alive(t: GroupTrack, max_age: int) -> bool:
        if not t.confirmed:
            return t.time_since_update == 0  # a tentative track dies at its first miss
        return t.time_since_update <= max_age

    def _update_track(self, t: GroupTrack, det, n_init: int):
        members, box, z, desc = det
        t.mean, t.cov = self.kf.update(t.mean, t.cov, z)
        t.members = set(members)
        t.box = box
        if desc is not None:
            t.gallery.append(desc)
        t.hits += 1
        t.time_since_update = 0
        if not t.confirmed and t.hits >= n_init:
            t.confirmed = True

    def _start_track(self, det, n_init: int):
        members, box, z, desc = det
        mean, cov = self.kf.initiate(z)
        t = GroupTrack(self._next_id, mean, cov, members, desc, self.s.gallery_budget)
        t.box = box
        t.confirmed = n_init <= 1
        self._next_id += 1
        self.tracks.append(t)

    def _associate(self, dets, kept_ids) -> tuple[list, list]:
        """The stages in order on the person trackers' engine (``tracking.engine.cascade``)."""
        n_t, n_d = len(self.tracks), len(dets)
        every_t, every_d = np.ones(n_t, bool), np.ones(n_d, bool)
        limited = Rule.COST_LIMITED
        stages = []
        if kept_ids:
            ids = np.array([t.id for t in self.tracks])
            kept = np.array([-1 if g is None else g for g in kept_ids])
            stages.append(Stage(every_t, every_d, lambda t, d: self._kept_cost(ids[t], kept[d]), limited, 1.0))
        if self.s.member_matching:
            limit = 1.0 - self.s.min_member_overlap
            stages.append(Stage(every_t, every_d, lambda t, d: self._member_cost(t, d, dets, limit), limited, limit))
        confirmed = np.array([t.confirmed for t in self.tracks], bool)
        since = np.array([t.time_since_update for t in self.tracks])
        levels = sorted(set(since[confirmed].tolist()))
        for cost, limit in ((self._appearance_cost, self.s.max_cosine_distance), (self._confirmed_motion_cost, self.gate)):
            stages += [Stage(confirmed & (since == level), every_d, lambda t, d, c=cost: c(t, d, dets), limited, limit)
                       for level in levels]
        stages.append(Stage(~confirmed, every_d, lambda t, d: self._motion_cost(t, d, dets), limited, self.gate))
        pairs, unmatched = cascade(stages, n_t, n_d)
        return [(int(t), int(d)) for t, d in pairs], [int(d) for d in unmatched]

    @staticmethod
    def _kept_cost(track_ids: np.ndarray, kept: np.ndarray):
        """A group the crowd rule kept under a group-track id takes that track (no gates)."""
        same = track_ids[:, None] == kept[None, :]
        return np.where(same, 0.0, np.inf), same

    def _member_cost(self, track_idx, det_idx, dets, limit):
        cost = np.ones((len(track_idx), len(det_idx)))
        for r, ti in enumerate(track_idx):
            tm = self.tracks[ti].members
            for c, di in enumerate(det_idx):
                dm = set(dets[di][0])
                cost[r, c] = 1.0 - len(tm & dm) / len(tm | dm)
        return cost, cost <= limit

    def _gated(self, ti, det_idx, dets) -> np.ndarray:
        t = self.tracks[ti]
        return self.kf.squared_mahalanobis(t.mean, t.cov, np.array([dets[j][2] for j in det_idx]))

    def _appearance_cost(self, track_idx, det_idx, dets):
        """Eq. 9: smallest cosine distance to the gallery, within tau2 and the motion gate."""
        tau = self.s.max_cosine_distance
        cost = np.full((len(track_idx), len(det_idx)), np.inf)
        for r, ti in enumerate(track_idx):
            gallery = self.tracks[ti].gallery
            if not gallery:
                continue
            g = np.asarray(gallery)
            m = self._gated(ti, det_idx, dets)
            for c, di in enumerate(det_idx):
                d = dets[di][3]
                if d is not None and m[c] <= self.gate:
                    cost[r, c] = float(np.min(1.0 - g @ d))
        return cost, cost <= tau

    def _motion_cost(self, track_idx, det_idx, dets):
        cost = np.array([self._gated(ti, det_idx, dets) for ti in track_idx])
        return cost, cost <= self.gate

    def _confirmed_motion_cost(self, track_idx, det_idx, dets):
        """Motion for confirmed tracks; with ``motion_needs_member`` a pair that shares no
        member is infeasible (the track would be handed to another group of people)."""
        cost, feasible = self._motion_cost(track_idx, det_idx, dets)
        if self.s.motion_needs_member:
            shares = np.array([[bool(self.tracks[ti].members & set(dets[di][0])) for di in det_idx]
                               for ti in track_idx], bool).reshape(cost.shape)
            feasible &= shares
        return cost, feasible


def group_descriptor(members: Sequence[Track], descriptors: Optional[np.ndarray]) -> Optional[np.ndarray]:
    """Eq. 7: the sum of this frame's member descriptors, L2-normalised (None without any).

    A member's descriptor is row ``det_index`` of ``descriptors`` (this frame's detections);
    without ``descriptors``, ``Track.embedding`` stands in (what the tracker reported)."""
    embs = []
    for t in members:
        if descriptors is not None:
            if t.det_index is not None and 0 <= t.det_index < len(descriptors):
                embs.append(np.asarray(descriptors[t.det_index], dtype=np.float64))
        elif t.embedding is not None:
            embs.append(np.asarray(t.embedding, dtype=np.float64))
    embs = [e for e in embs if np.all(np.isfinite(e))]
    if not embs:
        return None
    total = np.sum([e / max(float(np.linalg.norm(e)), 1e-12) for e in embs], axis=0)
    norm = float(np.linalg.norm(total))
    return None if norm < 1e-12 else total / norm

