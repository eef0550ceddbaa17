"""Depth-aware SORT (OCBP ReID step 2): SORT plus each person's camera-frame (x, z).

State ``[u v s r x z | u' v' s' x' z']`` (11-D), constant velocity. Cost of pairing a
detection with a track is ``-IoU + d^2`` where ``d^2`` is the squared Mahalanobis distance
of the measured ``(x, z)`` to the track's; where both have a position the pair is allowed
when ``d^2`` is inside the chi-square gate (2 dof), whatever the IoU (at 5 Hz a near person
walking across moves more than a box width per frame, and a person half hidden by a nearer
one is detected with a cut box: there IoU says little, the 3-D position does). A person
without a position (``xyz`` NaN: no depth) or a track that never had one is associated on
IoU alone (at least ``iou_threshold``), as plain SORT; a track gets its (x, z) from its
first detection that has one. The matching is SORT's (least total cost over all pairs,
then pairs outside their gate dropped) with ``d^2`` capped at the gate and a pair without
a comparable position charged the gate, so that with no depth at all it is SORT's on IoU.
The (x, z) motion noise is physical: white-noise acceleration (m/s^2) and an initial
velocity spread (m/s), turned into per-frame noise with the current frame period; when
that period changes (a dropped frame) the per-frame velocities are rescaled to it.
Reporting follows SORT with its ``min_hits`` in seconds: a track is reported when matched
and confirmed (consecutive hits after its first frame lasting ``min_hits_s``, in whole
frames of the current period: 1 at 5 Hz, SORT's 3 at 25 fps), and during that many first
frames of a run every matched track is. With ``keep_confirmed`` a confirmed track stays
confirmed through a coast (DeepSORT's track states), so a person found again after an
occlusion is reported at once. A track is deleted after ``max_age_s`` seconds unmatched,
counted in whole frames of the current frame period (time stamps of the frames, else
``frame_period_s``).
``Track.velocity`` is the camera-frame ``[vx, NaN, vz]`` in m/s (NaN while the track has no
position).
"""
from __future__ import annotations

import numpy as np

from edge_app.tracking.assignment import assign_then_gate, chi2_gate, iou_matrix
from edge_app.tracking.boxes import uvsr_to_xyxy, xyxy_to_uvsr
from edge_app.tracking.frame_clock import FrameClock, frames_in, frames_lasting
from edge_app.tracking.kalman import KalmanFilter, constant_velocity_model
from edge_app.tracking.settings import DepthSortSettings
from edge_app.tracking.sort import SORT_INITIAL_VAR, SORT_MEASUREMENT_VAR, SORT_PROCESS_VAR
from edge_app.tracking.track_store import TrackRecord, TrackStore, make_track
from edge_app.tracking.validation import validate_detections
from edge_app.types import Detections, Frame, Track

XZ = np.array([4, 5])            # state rows of x, z
XZ_VELOCITY = np.array([9, 10])  # state rows of x', z'
VELOCITY = np.arange(6, 11)      # state rows of every velocity (per frame)
POSITION_DOF = 2


class DepthSortTracker:
    """``update(detections, frame=None) -> list[Track]``; uses ``detections.xyz``."""

    name = "depth_sort"

    def __init__(self, settings: DepthSortSettings | None = None, min_box_px: float = 1e-3):
        s = self.settings = settings or DepthSortSettings()
        self.min_box_px = min_box_px
        self.kf = KalmanFilter(*constant_velocity_model(6, (0, 1, 2, 4, 5)))
        self.gate = chi2_gate(POSITION_DOF, s.gate_probability)
        p2 = s.position_std_m ** 2
        self._R = np.diag(np.r_[SORT_MEASUREMENT_VAR, p2, p2])
        self._R_box = self._R[:4, :4]
        self._R_xz = self._R[4:, 4:]
        self._H_box = self.kf.H[:4]
        self._H_xz = self.kf.H[4:]
        self._pi2 = s.position_init_std_m ** 2
        self._clock = FrameClock(s.frame_period_s)
        self.reset()

    def _initial_cov(self, dt: float) -> np.ndarray:
        """New track's covariance; velocities are in m per frame of period ``dt``."""
        vi2 = (self.settings.velocity_init_std_mps * dt) ** 2
        return np.diag(np.r_[SORT_INITIAL_VAR[:4], self._pi2, self._pi2, SORT_INITIAL_VAR[4:], vi2, vi2])

    def _process_noise(self, dt: float) -> np.ndarray:
        """White-noise acceleration ``a`` over one frame: the velocity (m/frame) changes by
        ``a dt^2``, the position by half that (diagonal form, as SORT's box noise)."""
        q2 = (self.settings.process_accel_mps2 * dt * dt) ** 2
        return np.diag(np.r_[SORT_PROCESS_VAR[:4], q2 / 4, q2 / 4, SORT_PROCESS_VAR[4:], q2, q2])

    def reset(self):
        """Forget every track; the next track is id 1 again."""
        self._store = TrackStore(self.kf.state_size)
        self._next_id = 1
        self._frame_count = 0
        self._clock.reset()
        self._period = None

    def _rescale_velocities(self, dt: float):
        """Velocities are steps per frame: when the frame period changes (a frame dropped
        or late), each step is rescaled to the new period so the prediction spans the time
        that passed (and the reported m/s stays right)."""
        prev, self._period = self._period, dt
        st = self._store
        if prev is None or dt == prev or not len(st):
            return
        k = dt / prev
        st.mean[:, VELOCITY] *= k
        st.cov[:, VELOCITY, :] *= k
        st.cov[:, :, VELOCITY] *= k

    def _predict(self, dt: float):
        # state index 2 is the box area s, 8 its velocity
        self._store.predict_sort_style(self.kf, self._process_noise(dt), area=2, area_velocity=8)

    def update(self, detections: Detections, frame: Frame | None = None) -> list[Track]:
        validate_detections(detections, self.min_box_px)
        s = self.settings
        dt = self._clock.period(frame)
        self._frame_count += 1
        self._rescale_velocities(dt)
        self._predict(dt)
        st = self._store
        boxes = np.asarray(detections.boxes, dtype=np.float64)
        n = len(boxes)
        xz = np.full((n, 2), np.nan)
        if detections.xyz is not None:
            xz = np.asarray(detections.xyz, dtype=np.float64)[:, [0, 2]]
        has_pos = np.isfinite(xz).all(axis=1)
        track_pos = np.array([r.extra["has_xz"] for r in st.records], dtype=bool)

        iou = iou_matrix(boxes, uvsr_to_xyxy(st.mean[:, :4]))
        # d^2 enters the cost capped at the gate, and a pair that cannot be compared in (x, z)
        # (either side without a position) is charged the gate. Uncapped, a pair dropped
        # anyway could push a good pair out of the optimum by its size alone; charged
        # nothing, a detection without depth (often a fragment of a hidden person) would
        # win over one whose position agrees. With nobody's depth known every pair costs
        # gate - IoU: SORT's matching exactly.
        cost = self.gate - iou
        feasible = iou >= s.iou_threshold
        rows, cols = np.flatnonzero(has_pos), np.flatnonzero(track_pos)
        if len(rows) and len(cols):
            d2 = self.kf.mahalanobis_sq(st.mean[cols], st.cov[cols], xz[rows], self._R_xz, self._H_xz).T
            block = np.ix_(rows, cols)
            cost[block] = np.minimum(d2, self.gate) - iou[block]
            feasible[block] = d2 <= self.gate
        matches, new_rows, _ = assign_then_gate(cost, feasible)
        P0 = self._initial_cov(dt)
        self._correct(detections, boxes, xz, has_pos, track_pos, matches, P0)
        self._birth(detections, boxes, xz, has_pos, new_rows, P0)

        out = []
        min_hits = frames_lasting(s.min_hits_s, dt)
        early = self._frame_count <= min_hits
        states = uvsr_to_xyxy(st.mean[:, :4])
        for i, r in enumerate(st.records):
            r.confirmed = r.hit_streak >= min_hits or (s.keep_confirmed and r.confirmed)
            if r.time_since_update == 0 and (r.confirmed or early):
                v = np.full(3, np.nan)
                if r.extra["has_xz"]:
                    v[[0, 2]] = st.mean[i, XZ_VELOCITY] / dt
                out.append(make_track(r, states[i], v))
        max_age = frames_in(s.max_age_s, dt)
        st.keep(np.array([r.time_since_update <= max_age for r in st.records], dtype=bool))
        return out

    def _correct(self, det, boxes, xz, has_pos, track_pos, matches, P0):
        st = self._store
        if not len(matches):
            return
        d, t = matches[:, 0], matches[:, 1]
        full = has_pos[d] & track_pos[t]
        box_only = ~full
        if full.any():
            z = np.concatenate([xyxy_to_uvsr(boxes[d[full]]), xz[d[full]]], axis=1)
            tf = t[full]
            st.mean[tf], st.cov[tf] = self.kf.update(st.mean[tf], st.cov[tf], z, self._R)
        if box_only.any():
            tb = t[box_only]
            st.mean[tb], st.cov[tb] = self.kf.update(st.mean[tb], st.cov[tb], xyxy_to_uvsr(boxes[d[box_only]]),
                                                     self._R_box, self._H_box)
        for di, ti in matches:
            r = st.records[ti]
            r.mark_matched(det, di)
            if has_pos[di] and not r.extra["has_xz"]:
                self._start_position(ti, xz[di], P0)

    def _start_position(self, row: int, xz: np.ndarray, P0: np.ndarray):
        """First (x, z) of a track that had none: set it with the initial uncertainty."""
        st = self._store
        idx = np.r_[XZ, XZ_VELOCITY]
        st.mean[row, XZ] = xz
        st.mean[row, XZ_VELOCITY] = 0.0
        st.cov[row, idx, :] = 0.0
        st.cov[row, :, idx] = 0.0
        st.cov[row, idx, idx] = P0[idx, idx]
        st.records[row].extra["has_xz"] = True

    def _birth(self, det, boxes, xz, has_pos, rows, P0):
        if not len(rows):
            return
        mean = np.zeros((len(rows), self.kf.state_size))
        mean[:, :4] = xyxy_to_uvsr(boxes[rows])
        mean[:, XZ] = np.where(has_pos[rows, None], xz[rows], 0.0)
        cov = np.repeat(P0[None], len(rows), axis=0)
        records = []
        for row in rows:
            rec = TrackRecord(id=self._next_id, hits=1, hit_streak=0, extra={"has_xz": bool(has_pos[row])})
            rec.take(det, row)
            records.append(rec)
            self._next_id += 1
        self._store.add(mean, cov, records)
