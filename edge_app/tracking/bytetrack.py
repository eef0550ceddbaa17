"""ByteTrack (Zhang et al. 2022): associate every detection box, high scores first.

1. tracked + lost tracks vs high-score detections (IoU, optionally x score);
2. still-unmatched tracked tracks vs low-score detections (IoU) — recovers occluded people;
   tracks unmatched after this become lost;
3. tracks born last frame (unconfirmed) vs the remaining high-score detections; an
   unconfirmed track that misses is deleted;
4. remaining high detections above ``new_track_threshold`` start unconfirmed tracks (on
   the first frame they are confirmed at once); lost tracks are deleted after ``max_lost_s``
   seconds, counted in whole frames of the current frame period (ByteTrack keeps
   ``track_buffer`` 30 frames at 30 fps and scales it by ``frame_rate / 30``).
Reported: confirmed tracks matched this frame. Ids are given when a track is confirmed.
"""
from __future__ import annotations

import numpy as np

from edge_app.tracking.assignment import iou_matrix, linear_assignment
from edge_app.tracking.boxes import xyah_to_xyxy, xyxy_to_xyah
from edge_app.tracking.frame_clock import FrameClock, frames_in
from edge_app.tracking.settings import ByteTrackSettings
from edge_app.tracking.track_store import TrackRecord, TrackStore, make_track
from edge_app.tracking.validation import validate_detections
from edge_app.tracking.xyah_filter import XyahFilter
from edge_app.types import Detections, Frame, Track

TRACKED, LOST = "tracked", "lost"


class ByteTracker:
    """``update(detections, frame=None) -> list[Track]``."""

    name = "bytetrack"

    def __init__(self, settings: ByteTrackSettings | None = None, min_box_px: float = 1e-3):
        self.settings = settings or ByteTrackSettings()
        self.min_box_px = min_box_px
        self.filter = XyahFilter(self.settings.std_weight_position, self.settings.std_weight_velocity)
        self._clock = FrameClock(self.settings.frame_period_s)
        self.reset()

    def reset(self):
        """Forget every track; the next track is id 1 again."""
        self._store = TrackStore(8)
        self._next_id = 1
        self._frame_count = 0
        self._clock.reset()

    def _associate(self, tracks, dets, boxes, predicted, min_iou, weights=None):
        """Match track rows ``tracks`` to detection rows ``dets``: returns (pairs, left tracks, left dets)."""
        if len(tracks) == 0 or len(dets) == 0:
            return [], tracks, dets
        sim = iou_matrix(predicted[tracks], boxes[dets])
        if weights is not None:
            sim = sim * weights[dets][None, :]
        m, ut, ud = linear_assignment(1.0 - sim, max_cost=1.0 - min_iou)
        pairs = [(tracks[i], dets[j]) for i, j in m]
        return pairs, tracks[ut], dets[ud]

    def update(self, detections: Detections, frame: Frame | None = None) -> list[Track]:
        validate_detections(detections, self.min_box_px)
        s = self.settings
        self._frame_count += 1
        max_lost = frames_in(s.max_lost_s, self._clock.period(frame))
        st = self._store
        boxes = np.asarray(detections.boxes, dtype=np.float64)
        scores = np.asarray(detections.scores, dtype=np.float64)
        high = np.flatnonzero(scores >= s.high_threshold)
        low = np.flatnonzero((scores >= s.low_threshold) & (scores < s.high_threshold))

        if len(st):
            lost = np.array([r.extra["state"] == LOST for r in st.records])
            st.mean[lost, 7] = 0.0  # a lost box stops changing height (ByteTrack)
            st.mean, st.cov = self.filter.predict(st.mean, st.cov)
        for r in st.records:
            r.age += 1
            r.time_since_update += 1
            r.det_index = None
        predicted = xyah_to_xyxy(st.mean[:, :4])
        state = np.array([r.extra["state"] for r in st.records], dtype=object)
        confirmed = np.array([r.confirmed for r in st.records], dtype=bool)
        pool = np.flatnonzero(confirmed)
        unconfirmed = np.flatnonzero(~confirmed)

        weights = scores if s.fuse_score else None
        first, left_pool, left_high = self._associate(pool, high, boxes, predicted, s.first_iou_threshold, weights)
        left_tracked = left_pool[state[left_pool] == TRACKED]
        second, left_tracked, _ = self._associate(left_tracked, low, boxes, predicted, s.second_iou_threshold)
        third, dead_unconfirmed, left_high = self._associate(unconfirmed, left_high, boxes, predicted,
                                                             s.unconfirmed_iou_threshold, weights)
        pairs = first + second + third
        if pairs:
            t = np.array([p[0] for p in pairs])
            d = np.array([p[1] for p in pairs])
            st.mean[t], st.cov[t] = self.filter.update(st.mean[t], st.cov[t], xyxy_to_xyah(boxes[d]))
            for ti, di in pairs:
                r = st.records[ti]
                r.mark_matched(detections, di)
                r.extra["state"] = TRACKED
                if not r.confirmed:
                    self._confirm(r)
        for ti in left_tracked:
            st.records[ti].extra["state"] = LOST

        out = []
        states = xyah_to_xyxy(st.mean[:, :4])
        for i, r in enumerate(st.records):
            if r.confirmed and r.time_since_update == 0:
                out.append(make_track(r, states[i], st.mean[i, 4:6]))
        keep = np.ones(len(st), dtype=bool)
        keep[dead_unconfirmed] = False
        for i, r in enumerate(st.records):
            if r.time_since_update > max_lost:
                keep[i] = False
        st.keep(keep)

        born = left_high[scores[left_high] >= s.new_track_threshold]
        out.extend(self._birth(detections, boxes, born))
        return out

    def _confirm(self, r: TrackRecord):
        r.confirmed = True
        r.id = self._next_id
        self._next_id += 1

    def _birth(self, det: Detections, boxes: np.ndarray, rows: np.ndarray) -> list[Track]:
        if not len(rows):
            return []
        mean, cov = self.filter.initiate(xyxy_to_xyah(boxes[rows]))
        records, out = [], []
        for k, row in enumerate(rows):
            rec = TrackRecord(id=0, extra={"state": TRACKED})
            rec.take(det, row)
            if self._frame_count == 1:
                # Tracks of the first frame are confirmed at once (ByteTrack).
                self._confirm(rec)
                out.append(make_track(rec, boxes[row], mean[k, 4:6]))
            records.append(rec)
        self._store.add(mean, cov, records)
        return out
