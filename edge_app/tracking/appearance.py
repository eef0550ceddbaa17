"""DeepSORT-style appearance tracker (REGROUP step 2).

Kalman filter on ``[cx cy a h]`` + velocities. Each track keeps a gallery of its last
``gallery_budget`` L2-normalised descriptors. Association per frame (stages, cost-limited,
tracks x detections):

1. matching cascade over confirmed tracks, most recently seen first (time since update
   1, 2, ... A_max frames: one stage each): cost = smallest cosine distance between a
   detection's descriptor and the track's gallery, allowed only within
   ``max_cosine_distance`` and where the box's squared Mahalanobis distance passes
   chi2(4 dof, ``gate_probability``) = 9.4877;
2. IoU matching (``1 - IoU <= max_iou_distance``) of the rest against tentative tracks and
   tracks missed only in the last frame.

Unmatched detections start tracks (with ``birth_quantile`` > 0 only those scoring at or
above that quantile of the scores seen, a rule free of the detector's score scale; the
others can only continue a track, except inside the frame's birth hint: where a lost target
could be, tracking.birth_hint). New tracks are tentative until ``n_init`` hits (a tentative track that misses is deleted);
confirmed tracks are deleted after ``max_age_s`` seconds without a match (A_max: the fewest
whole frames of the frame clock lasting that long). Reported: confirmed
tracks matched this frame (and, with ``report_coasting_s``, confirmed tracks coasting that
long, on their prediction), with ``Track.embedding`` = the gallery descriptor that best
matches this frame's descriptor. With ``colour_weight`` w > 0 and the frame's image, each
descriptor is joined by the person's clothing colour (HSV histograms of head, torso and legs,
:func:`~edge_app.inference.colour.colour_descriptors`) so that one dot product gives
(1 - w) x the CNN cosine + w x the mean band cosine; the gallery keeps the joined vectors and
``Track.embedding`` stays the CNN part. A frame without an image (or a box without pixels) has
no colour: its colour part is zero, which counts as no colour match. Without descriptors (``detections.embeddings`` is None)
the cascade uses ``1 - IoU`` (still Mahalanobis-gated), i.e. motion only. The lifecycle is
:class:`~edge_app.tracking.engine.TrackerEngine`'s.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from edge_app.inference.colour import colour_descriptors
from edge_app.tracking.assignment import chi2_gate, iou_matrix
from edge_app.tracking.boxes import xyah_to_xyxy, xyxy_to_xyah
from edge_app.tracking.engine import FrameContext, Rule, Stage, TrackerEngine
from edge_app.tracking.frame_clock import frames_in, frames_lasting
from edge_app.tracking.gallery import Gallery
from edge_app.tracking.score_scale import ScoreQuantiles
from edge_app.tracking.settings import AppearanceSettings
from edge_app.tracking.track_store import TrackRecord, make_track
from edge_app.tracking.xyah_filter import XyahFilter
from edge_app.types import Track

BOX_DOF = 4
COLOUR_SPACE = "hsv"   # hue x saturation + grey levels: issue 15's best band colour on PETS09 gt crops


@dataclass
class AppearanceFrame(FrameContext):
    emb: Optional[np.ndarray] = None   # [N, D] float32 descriptors, or None
    xyah: Optional[np.ndarray] = None  # [N, 4] detections as cx cy a h


class AppearanceTracker(TrackerEngine):
    """``update(detections, frame=None) -> list[Track]``; uses ``detections.embeddings``."""

    name = "appearance"
    state_size = 8
    drop_tentative_on_miss = True
    uses_birth_hint = True

    def __init__(self, settings: AppearanceSettings | None = None, min_box_px: float = 1e-3):
        s = self.settings = settings or AppearanceSettings()
        self.filter = XyahFilter(s.std_weight_position, s.std_weight_velocity)
        self.gate = chi2_gate(BOX_DOF, s.gate_probability)
        self._colour_dim = colour_descriptors(np.zeros((1, 1, 3), np.uint8), np.zeros((1, 4)), COLOUR_SPACE)[0].size
        super().__init__(s.frame_period_s, min_box_px)

    @property
    def reads_image(self) -> bool:
        """Whether ``update`` uses the frame's image (the colour part)."""
        return self.settings.colour_weight > 0

    def gallery(self, track_id: int) -> np.ndarray:
        """The stored CNN descriptors of a live track, oldest first ``[K, D]``."""
        for r in self._store.records:
            if r.id == track_id:
                if r.gallery is None:
                    return np.zeros((0, 0), np.float32)
                return np.stack([self._cnn_part(v) for v in r.gallery.stored()])
        raise KeyError(f"no live track with id {track_id}")

    def reset(self):
        super().reset()
        self._scale = ScoreQuantiles()
        self._bgr = None

    def update(self, detections, frame=None, birth_hint=None) -> list[Track]:
        self._bgr = None if frame is None else frame.bgr   # the colour part reads this frame's image
        try:
            return super().update(detections, frame, birth_hint)
        finally:
            self._bgr = None

    def _context(self, detections, boxes, dt) -> AppearanceFrame:
        if self.settings.birth_quantile > 0:
            self._scale.add(detections.scores)
        emb = None if detections.embeddings is None else np.asarray(detections.embeddings, np.float32)
        if emb is not None and self.settings.colour_weight > 0:
            emb = self._with_colour(emb, boxes)
        return AppearanceFrame(detections, boxes, dt, self._frame_count, emb=emb, xyah=xyxy_to_xyah(boxes))

    def _with_colour(self, emb: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """``[N, D + 3C]``: sqrt(1 - w) x the CNN descriptor, sqrt(w / 3) x the three band
        histograms (each unit length, zero where unknown)."""
        w = self.settings.colour_weight
        if self._bgr is None:
            col = np.zeros((len(emb), self._colour_dim), np.float32)
        else:
            col = colour_descriptors(self._bgr, boxes, COLOUR_SPACE).reshape(len(emb), self._colour_dim)
            col = np.nan_to_num(col, nan=0.0)
        return np.concatenate([np.sqrt(1.0 - w) * emb, np.sqrt(w / 3.0) * col], axis=1).astype(np.float32)


    def _predict(self, ctx: AppearanceFrame):
        st = self._store
        st.mean, st.cov = self.filter.predict(st.mean, st.cov)

    def _stages(self, ctx: AppearanceFrame) -> list[Stage]:
        s = self.settings
        st = self._store
        iou = iou_matrix(xyah_to_xyxy(st.mean[:, :4]), ctx.boxes)
        tsu = np.array([r.time_since_update for r in st.records], dtype=int)
        confirmed = np.array([r.confirmed for r in st.records], dtype=bool)
        every_det = np.ones(len(ctx.boxes), bool)

        def appearance_cost(t, d):
            if ctx.emb is not None:
                cost = np.empty((len(t), len(d)))
                for k, row in enumerate(t):
                    g = st.records[row].gallery
                    # A track that never had a descriptor cannot match on appearance.
                    cost[k] = 1.0 - (g.view() @ ctx.emb[d].T).max(axis=0) if g is not None else np.inf
            else:
                cost = 1.0 - iou[np.ix_(t, d)]
            return cost, self.filter.mahalanobis_sq(st.mean[t], st.cov[t], ctx.xyah[d]) <= self.gate

        def iou_cost(t, d):
            return 1.0 - iou[np.ix_(t, d)], None

        cascade_limit = s.max_cosine_distance if ctx.emb is not None else s.max_iou_distance
        stages = [Stage(confirmed & (tsu == level), every_det, appearance_cost, Rule.COST_LIMITED, cascade_limit)
                  for level in range(1, self.max_age_frames(ctx) + 1)]
        stages.append(Stage(~confirmed | (tsu == 1), every_det, iou_cost, Rule.COST_LIMITED, s.max_iou_distance))
        return stages

    def _correct(self, ctx: AppearanceFrame, t: np.ndarray, d: np.ndarray):
        st = self._store
        st.mean[t], st.cov[t] = self.filter.update(st.mean[t], st.cov[t], xyxy_to_xyah(ctx.boxes[d]))

    def _matched(self, ctx: AppearanceFrame, row: int, det: int):
        r = self._store.records[row]
        if r.hits >= self.settings.n_init:
            r.confirmed = True
        if ctx.emb is not None:
            self._remember(r, ctx.emb[det])

    def _coast_report_frames(self, ctx: AppearanceFrame) -> int:
        return frames_in(self.settings.report_coasting_s, ctx.dt)

    def max_age_frames(self, ctx: AppearanceFrame) -> int:
        return frames_lasting(self.settings.max_age_s, ctx.dt)

    def _remember(self, r: TrackRecord, v: np.ndarray):
        """Best-matching stored descriptor becomes the track's embedding; then store ``v``."""
        if r.gallery is None:
            r.gallery = Gallery(self.settings.gallery_budget, v.shape[0])
        stored = r.gallery.view()
        best = stored[int(np.argmax(stored @ v))] if r.gallery.count else v
        r.embedding = self._cnn_part(best)
        r.gallery.add(v)

    def _cnn_part(self, v: np.ndarray) -> np.ndarray:
        """The CNN descriptor of a (possibly colour-joined) gallery vector, unit length again."""
        w = self.settings.colour_weight
        if w <= 0:
            return v.copy()
        n = len(v) - self._colour_dim
        return (v[:n] / np.sqrt(1.0 - w)).astype(np.float32)

    def _birth_rows(self, ctx: AppearanceFrame, unmatched: np.ndarray) -> np.ndarray:
        s = self.settings
        if s.birth_quantile <= 0:
            return unmatched
        floor = self._scale.threshold(s.birth_quantile, 0.0, s.birth_min_count)
        keep = np.asarray(ctx.detections.scores)[unmatched] >= floor
        if ctx.birth_hint is not None and len(unmatched):
            keep |= ctx.birth_hint.admits(ctx.boxes[unmatched])   # where a lost person could be
        return unmatched[keep]

    def _initiate(self, ctx: AppearanceFrame, rows: np.ndarray):
        return self.filter.initiate(xyxy_to_xyah(ctx.boxes[rows]))

    def _born(self, ctx: AppearanceFrame, rec: TrackRecord, det: int):
        rec.confirmed = rec.hits >= self.settings.n_init
        if ctx.emb is not None:
            self._remember(rec, ctx.emb[det])

    def _boxes(self, mean: np.ndarray) -> np.ndarray:
        return xyah_to_xyxy(mean[:, :4])

    def _track(self, ctx: AppearanceFrame, row: int, rec: TrackRecord, box: np.ndarray) -> Track:
        return make_track(rec, box, velocity_px=self._store.mean[row, 4:6])
