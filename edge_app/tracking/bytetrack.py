"""ByteTrack (Zhang et al. 2022): associate every detection box, high scores first.

Stages (each over what is still unmatched; all cost-limited, tracks x detections):
1. confirmed tracks (tracked and lost) vs high-score detections (IoU, optionally x score);
2. confirmed tracks tracked in the last frame vs low-score detections (IoU) — recovers
   occluded people; a confirmed track unmatched after this is lost;
3. tentative tracks (born last frame) vs the remaining high-score detections; a tentative
   track that misses is deleted.
Remaining high detections above ``new_track_threshold`` start tentative tracks (on the
first frame they are confirmed at once); lost tracks are deleted after ``max_lost_s``
seconds, counted in whole frames of the current frame period (ByteTrack keeps
``track_buffer`` 30 frames at 30 fps and scales it by ``frame_rate / 30``).
Reported: confirmed tracks matched this frame (and, with ``report_coasting_s``, confirmed
tracks missed that long, on their prediction). Ids are given when a track is confirmed.
With ``threshold_scale: quantile`` the high and new-track thresholds are quantiles of the
scores seen since reset (``score_scale.ScoreQuantiles``), not scores.

Levers from later trackers, each a setting that is off by default (ByteTrack's behaviour):
``iou_kind: height_modulated`` (Hybrid-SORT's HMIoU in every stage), ``nsa_measurement_noise``
(StrongSORT's NSA Kalman: measurement noise x (1 - score)), ``reupdate_after_miss`` (OC-SORT's
ORU) and ``direction_weight`` (OC-SORT's OCM, first stage); see :mod:`observation_centric`.

Not implemented: the reference's ``remove_duplicate_stracks`` (a tracked and a lost track
whose boxes overlap at IoU > 0.85 are merged, the younger one dropped). Here a lost track
is matched in stage 1 together with the tracked ones, so the duplicate it guards against
(a lost track re-found while its replacement is tracked) arises only when both survive
as separate tracks; we report both. The lifecycle is
:class:`~edge_app.tracking.engine.TrackerEngine`'s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge_app.tracking import observation_centric as oc
from edge_app.tracking.assignment import height_iou_matrix, iou_matrix
from edge_app.tracking.boxes import xyah_to_xyxy, xyxy_to_xyah
from edge_app.tracking.engine import FrameContext, Rule, Stage, TrackerEngine
from edge_app.tracking.frame_clock import frames_in
from edge_app.tracking.score_scale import ScoreQuantiles
from edge_app.tracking.settings import ByteTrackSettings
from edge_app.tracking.track_store import TrackRecord, TrackState, make_track
from edge_app.tracking.xyah_filter import XyahFilter
from edge_app.types import Track


NSA_MIN_SCALE = 1e-2   # NSA: a score of 1 keeps this much of R (the innovation stays invertible)


@dataclass
class ByteFrame(FrameContext):
    scores: np.ndarray = None
    predicted: np.ndarray = None   # [M, 4] predicted track boxes
    high: float = 0.0              # this frame's first-association threshold (score)
    new_track: float = 0.0         # this frame's track-start threshold (score)


class ByteTracker(TrackerEngine):
    """``update(detections, frame=None) -> list[Track]``."""

    name = "bytetrack"
    state_size = 8
    drop_tentative_on_miss = True
    ids_at_confirmation = True

    def __init__(self, settings: ByteTrackSettings | None = None, min_box_px: float = 1e-3):
        self.settings = settings or ByteTrackSettings()
        self.filter = XyahFilter(self.settings.std_weight_position, self.settings.std_weight_velocity)
        super().__init__(self.settings.frame_period_s, min_box_px)

    def reset(self):
        super().reset()
        self._scale = ScoreQuantiles()

    def _context(self, detections, boxes, dt) -> ByteFrame:
        s = self.settings
        scores = np.asarray(detections.scores, dtype=np.float64)
        high, new = s.high_threshold, s.new_track_threshold
        if s.threshold_scale == "quantile":
            self._scale.add(scores)
            high = self._scale.threshold(s.high_quantile, high, s.quantile_min_count)
            new = self._scale.threshold(s.new_track_quantile, new, s.quantile_min_count)
        return ByteFrame(detections, boxes, dt, self._frame_count, scores=scores, high=high, new_track=new)

    def _predict(self, ctx: ByteFrame):
        st = self._store
        lost = np.array([r.state is TrackState.LOST for r in st.records], dtype=bool)
        st.mean[lost, 7] = 0.0  # a lost box stops changing height (ByteTrack)
        st.mean, st.cov = self.filter.predict(st.mean, st.cov)

    def _stages(self, ctx: ByteFrame) -> list[Stage]:
        s = self.settings
        ctx.predicted = xyah_to_xyxy(self._store.mean[:, :4])
        confirmed = np.array([r.confirmed for r in self._store.records], dtype=bool)
        tracked = np.array([r.state is TrackState.CONFIRMED for r in self._store.records], dtype=bool)
        high = ctx.scores >= ctx.high
        low = (ctx.scores >= s.low_threshold) & ~high
        first_max = 1.0 - s.first_iou_threshold
        return [Stage(confirmed, high, self._cost(ctx, s.fuse_score, s.direction_weight, first_max),
                      Rule.COST_LIMITED, first_max + s.direction_weight / 2),
                Stage(tracked, low, self._cost(ctx, False), Rule.COST_LIMITED, 1.0 - s.second_iou_threshold),
                Stage(~confirmed, high, self._cost(ctx, s.fuse_score), Rule.COST_LIMITED,
                      1.0 - s.unconfirmed_iou_threshold)]

    def _overlap(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        sim = iou_matrix(a, b)
        return sim * height_iou_matrix(a, b) if self.settings.iou_kind == "height_modulated" else sim

    def _cost(self, ctx: ByteFrame, fuse: bool, direction_weight: float = 0.0, max_cost: float = np.inf):
        """``1 - similarity`` (IoU or HMIoU, x score when ``fuse``); with OCM the direction
        term is added to the similarity and the gate stays on the overlap alone."""
        def cost(t, d):
            sim = self._overlap(ctx.predicted[t], ctx.boxes[d])
            if fuse:
                sim = sim * ctx.scores[d][None, :]
            if direction_weight <= 0:
                return 1.0 - sim, None
            delta = max(1, frames_in(self.settings.direction_delta_s, ctx.dt))
            obs = [self._store.records[i].observations for i in t]
            term = oc.direction_consistency(obs, ctx.boxes[d][:, :2] / 2 + ctx.boxes[d][:, 2:] / 2, delta)
            return 1.0 - sim - direction_weight * term * ctx.scores[d][None, :], 1.0 - sim <= max_cost
        return cost

    def _keeps_observations(self) -> bool:
        return self.settings.reupdate_after_miss or self.settings.direction_weight > 0

    def _noise_scale(self, scores: np.ndarray):
        if not self.settings.nsa_measurement_noise:
            return None
        return np.clip(1.0 - scores, NSA_MIN_SCALE, 1.0)

    def _correct(self, ctx: ByteFrame, t: np.ndarray, d: np.ndarray):
        st = self._store
        z = xyxy_to_xyah(ctx.boxes[d])
        scale = self._noise_scale(ctx.scores[d])
        refound = np.array([self.settings.reupdate_after_miss and st.records[i].time_since_update > 1
                            and st.records[i].observations is not None for i in t], dtype=bool)
        plain = ~refound
        if plain.any():
            st.mean[t[plain]], st.cov[t[plain]] = self.filter.update(
                st.mean[t[plain]], st.cov[t[plain]], z[plain], None if scale is None else scale[plain])
        for k in np.flatnonzero(refound):
            rec = st.records[t[k]]
            st.mean[t[k]], st.cov[t[k]] = oc.reupdate(self.filter, rec.observations, rec.time_since_update, z[k],
                                                      None if scale is None else float(scale[k]))
        if self._keeps_observations():
            for k, i in enumerate(t):
                st.records[i].observations.observe(ctx.frame_count, z[k], st.mean[i], st.cov[i])

    def _is_confirmed(self, ctx: ByteFrame, rec: TrackRecord) -> bool:
        return rec.confirmed or rec.time_since_update == 0   # confirmed by its first match

    def _coast_report_frames(self, ctx: ByteFrame) -> int:
        return frames_in(self.settings.report_coasting_s, ctx.dt)

    def max_age_frames(self, ctx: ByteFrame) -> int:
        return frames_in(self.settings.max_lost_s, ctx.dt)

    def _birth_rows(self, ctx: ByteFrame, unmatched: np.ndarray) -> np.ndarray:
        high = unmatched[ctx.scores[unmatched] >= ctx.high]
        return high[ctx.scores[high] >= ctx.new_track]

    def _initiate(self, ctx: ByteFrame, rows: np.ndarray):
        return self.filter.initiate(xyxy_to_xyah(ctx.boxes[rows]))

    def _born(self, ctx: ByteFrame, rec: TrackRecord, det: int):
        rec.confirmed = ctx.frame_count == 1   # tracks of the first frame are confirmed at once
        if self._keeps_observations():
            z = xyxy_to_xyah(ctx.boxes[det:det + 1])
            mean, cov = self.filter.initiate(z)
            rec.observations = oc.first_observation(ctx.frame_count, z[0], mean[0], cov[0])

    def _boxes(self, mean: np.ndarray) -> np.ndarray:
        return xyah_to_xyxy(mean[:, :4])

    def _track(self, ctx: ByteFrame, row: int, rec: TrackRecord, box: np.ndarray) -> Track:
        if rec.age == 1:
            box = ctx.boxes[rec.det_index]   # a track born this frame reports its detection's box
        return make_track(rec, box, velocity_px=self._store.mean[row, 4:6])
