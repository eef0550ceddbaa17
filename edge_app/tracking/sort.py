"""SORT (Bewley et al. 2016): constant-velocity Kalman filter on ``[u v s r]`` + IoU Hungarian.

Association is SORT's: the matching of highest total IoU over all pairs, then pairs under
``iou_threshold`` dropped (:func:`~edge_app.tracking.assignment.assign_then_gate`).

A track is reported in a frame when it was matched in that frame and has been matched
``min_hits`` frames in a row after the frame that created it (during the first
``min_hits`` frames of a run every matched track is reported, as in SORT). It is deleted
after ``max_age`` frames without a match. Coasting tracks are not reported.
"""
from __future__ import annotations

import numpy as np

from edge_app.tracking.assignment import assign_then_gate, iou_matrix
from edge_app.tracking.boxes import uvsr_to_xyxy, xyxy_to_uvsr
from edge_app.tracking.kalman import KalmanFilter, constant_velocity_model
from edge_app.tracking.settings import SortSettings
from edge_app.tracking.track_store import TrackRecord, TrackStore, make_track
from edge_app.tracking.validation import validate_detections
from edge_app.types import Detections, Frame, Track

# Noise variances of SORT's published filter, state [u v s r u' v' s'].
SORT_MEASUREMENT_VAR = np.array([1.0, 1.0, 10.0, 10.0])
SORT_INITIAL_VAR = np.array([10.0, 10.0, 10.0, 10.0, 1e4, 1e4, 1e4])   # velocities unknown at birth
SORT_PROCESS_VAR = np.array([1.0, 1.0, 1.0, 1.0, 1e-2, 1e-2, 1e-4])


class SortTracker:
    """IoU-only SORT. ``update(detections, frame=None) -> list[Track]``."""

    name = "sort"

    def __init__(self, settings: SortSettings | None = None, min_box_px: float = 1e-3):
        self.settings = settings or SortSettings()
        self.min_box_px = min_box_px
        self.kf = KalmanFilter(*constant_velocity_model(4, (0, 1, 2)))
        self._R = np.diag(SORT_MEASUREMENT_VAR)
        self._P0 = np.diag(SORT_INITIAL_VAR)
        self._Q = np.diag(SORT_PROCESS_VAR)
        self.reset()

    def reset(self):
        """Forget every track; the next track is id 1 again."""
        self._store = TrackStore(self.kf.state_size)
        self._next_id = 1
        self._frame_count = 0

    def _predict(self):
        # state index 2 is the box area s, 6 its velocity
        self._store.predict_sort_style(self.kf, self._Q, area=2, area_velocity=6)

    def update(self, detections: Detections, frame: Frame | None = None) -> list[Track]:
        validate_detections(detections, self.min_box_px)
        s = self.settings
        self._frame_count += 1
        self._predict()
        st = self._store
        boxes = np.asarray(detections.boxes, dtype=np.float64)
        predicted = uvsr_to_xyxy(st.mean[:, :4])
        iou = iou_matrix(boxes, predicted)
        matches, new_rows, _ = assign_then_gate(-iou, iou >= s.iou_threshold)
        if len(matches):
            d, t = matches[:, 0], matches[:, 1]
            st.mean[t], st.cov[t] = self.kf.update(st.mean[t], st.cov[t], xyxy_to_uvsr(boxes[d]), self._R)
            for di, ti in matches:
                st.records[ti].mark_matched(detections, di)
        self._birth(detections, boxes, new_rows)
        out = []
        early = self._frame_count <= s.min_hits
        states = uvsr_to_xyxy(st.mean[:, :4])
        for i, r in enumerate(st.records):
            r.confirmed = r.hit_streak >= s.min_hits
            if r.time_since_update == 0 and (r.confirmed or early):
                out.append(make_track(r, states[i], st.mean[i, 4:6]))
        st.keep(np.array([r.time_since_update <= s.max_age for r in st.records], dtype=bool))
        return out

    def _birth(self, det: Detections, boxes: np.ndarray, rows: np.ndarray):
        if not len(rows):
            return
        mean = np.zeros((len(rows), self.kf.state_size))
        mean[:, :4] = xyxy_to_uvsr(boxes[rows])
        cov = np.repeat(self._P0[None], len(rows), axis=0)
        records = []
        for row in rows:
            # SORT counts min_hits after the creating frame: a new track starts at streak 0.
            rec = TrackRecord(id=self._next_id, hits=1, hit_streak=0)
            rec.take(det, row)
            records.append(rec)
            self._next_id += 1
        self._store.add(mean, cov, records)
