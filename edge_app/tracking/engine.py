"""One tracker engine: the track lifecycle written once, association declared per tracker.

:class:`TrackerEngine` owns the store (Kalman states + one :class:`TrackRecord` per track),
the ids, the frame clock, the predict step's book-keeping (age, time since update, hit
streak), confirmation, deletion, birth and reporting. A tracker supplies its motion model
(``_predict``, ``_correct``, ``_initiate``, ``_boxes``), its lifecycle rules as settings
(``max_age_frames``, ``drop_tentative_on_miss``, ``ids_at_confirmation``, ``_is_confirmed``)
and declares its association as a list of :class:`Stage`\\ s that :func:`cascade` runs in
order, each over the tracks and detections still unmatched:

    Stage(tracks=mask over track rows, dets=mask over detection rows,
          cost=fn(track_rows, det_rows) -> (cost [T, D], feasible [T, D] or None),
          rule=Rule.ASSIGN_THEN_GATE | Rule.COST_LIMITED, max_cost=...)

Every cost matrix is tracks x detections. ``ASSIGN_THEN_GATE`` is SORT's (the least total
cost over all pairs, then pairs not ``feasible`` dropped); ``COST_LIMITED`` is DeepSORT's
and ByteTrack's (pairs above ``max_cost`` or not ``feasible`` never used).

One frame, in this order: validate; clock; the boxes in ``box_convention`` (``tracking.box_*``:
what the tracker tracks and reports; the detections passed on are not changed); predict (motion, then ages; diverged states
dropped); the stages; correct the matched tracks and mark them; confirmation of every
track; deletion (``time_since_update > max_age_frames``, and a tentative track that missed
when ``drop_tentative_on_miss``); birth of the detections ``_birth_rows`` picks (with the
frame's birth hint where the tracker ``uses_birth_hint``); ids for
newly confirmed tracks when ``ids_at_confirmation``; states; reporting (matched this frame
and confirmed, or every matched track while ``_report_all_matched``; a confirmed track
coasting at most ``_coast_report_frames`` frames, on its prediction), in store order.
"""
from __future__ import annotations

import abc
import enum
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from edge_app.tracking.assignment import EMPTY_MATCHES, assign_then_gate, linear_assignment
from edge_app.tracking.birth_hint import BirthHint
from edge_app.tracking.boxes import BoxConvention
from edge_app.tracking.frame_clock import FrameClock
from edge_app.tracking.track_store import TrackRecord, TrackState, TrackStore, make_track
from edge_app.tracking.validation import validate_detections
from edge_app.types import Detections, Frame, Track


class Rule(enum.Enum):
    """How one stage turns its cost matrix into matches."""

    ASSIGN_THEN_GATE = "assign-then-gate"   # SORT: optimum over all pairs, infeasible pairs dropped
    COST_LIMITED = "cost-limited"           # DeepSORT/ByteTrack: pairs over max_cost never used


CostFn = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, Optional[np.ndarray]]]


@dataclass(frozen=True)
class Stage:
    """One association stage over the tracks in ``tracks`` and detections in ``dets``
    (boolean masks) that are still unmatched when it runs."""

    tracks: np.ndarray
    dets: np.ndarray
    cost: CostFn
    rule: Rule
    max_cost: float = np.inf


def cascade(stages: list[Stage], n_tracks: int, n_dets: int) -> tuple[np.ndarray, np.ndarray]:
    """Run ``stages`` in order; returns ``(pairs [K, 2] (track row, det row) in stage order,
    unmatched detection rows)``. A stage with no track or no detection left is skipped."""
    free_t = np.ones(n_tracks, dtype=bool)
    free_d = np.ones(n_dets, dtype=bool)
    found = []
    for stage in stages:
        t = np.flatnonzero(stage.tracks & free_t)
        d = np.flatnonzero(stage.dets & free_d)
        if not len(t) or not len(d):
            continue
        cost, feasible = stage.cost(t, d)
        if stage.rule is Rule.ASSIGN_THEN_GATE:
            m, _, _ = assign_then_gate(cost, np.ones(cost.shape, bool) if feasible is None else feasible)
        else:
            m, _, _ = linear_assignment(cost, stage.max_cost, feasible=feasible)
        if len(m):
            pairs = np.stack([t[m[:, 0]], d[m[:, 1]]], axis=1)
            free_t[pairs[:, 0]] = False
            free_d[pairs[:, 1]] = False
            found.append(pairs)
    pairs = np.concatenate(found, axis=0) if found else EMPTY_MATCHES
    return pairs, np.flatnonzero(free_d)


@dataclass
class FrameContext:
    """What one ``update`` works on; trackers add their own per-frame arrays by subclassing."""

    detections: Detections
    boxes: np.ndarray          # [N, 4] float64 x1 y1 x2 y2
    dt: float                  # seconds since the previous frame (the clock's period)
    frame_count: int           # frames seen since reset, this one included
    birth_hint: Optional[BirthHint] = None   # where a lost person could be (``update``'s)


class TrackerEngine(abc.ABC):
    """Base of every person tracker: ``update(detections, frame=None) -> list[Track]``."""

    name = "engine"
    state_size = 0
    drop_tentative_on_miss = False   # a tentative track that misses a frame is deleted
    ids_at_confirmation = False      # ids are given when a track is confirmed (else at birth)
    uses_birth_hint = False          # ``_birth_rows`` reads ``update``'s birth_hint (others ignore it)

    def __init__(self, frame_period_s: float, min_box_px: float = 1e-3):
        self.min_box_px = min_box_px
        self.box_convention = BoxConvention()   # make_tracker sets tracking.box_* here
        self._clock = FrameClock(frame_period_s)
        self.reset()

    def reset(self):
        """Forget every track; the next track is id 1 again."""
        self._store = TrackStore(self.state_size)
        self._next_id = 1
        self._frame_count = 0
        self._clock.reset()

    # ------------------------------------------------------------------ what a tracker declares

    def _context(self, detections: Detections, boxes: np.ndarray, dt: float) -> FrameContext:
        return FrameContext(detections, boxes, dt, self._frame_count)

    @abc.abstractmethod
    def _predict(self, ctx: FrameContext) -> None:
        """Advance every Kalman state one frame (the store holds at least one track)."""

    @abc.abstractmethod
    def _stages(self, ctx: FrameContext) -> list[Stage]:
        """This tracker's association stages, run in order by ``cascade``."""

    @abc.abstractmethod
    def _correct(self, ctx: FrameContext, tracks: np.ndarray, dets: np.ndarray) -> None:
        """Kalman update of track rows ``tracks`` with detection rows ``dets``."""

    def _matched(self, ctx: FrameContext, row: int, det: int) -> None:
        """After ``mark_matched``: per-track data of this tracker (gallery, position)."""

    def _is_confirmed(self, ctx: FrameContext, rec: TrackRecord) -> bool:
        return rec.confirmed

    @abc.abstractmethod
    def max_age_frames(self, ctx: FrameContext) -> int:
        """Unmatched frames after which a track is deleted, at this frame's period."""

    def _birth_rows(self, ctx: FrameContext, unmatched: np.ndarray) -> np.ndarray:
        return unmatched

    @abc.abstractmethod
    def _initiate(self, ctx: FrameContext, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Initial ``(mean [K, n], cov [K, n, n])`` of tracks born from detection rows ``rows``."""

    def _born(self, ctx: FrameContext, rec: TrackRecord, det: int) -> None:
        """A new record (its detection taken): this tracker's fields and confirmation."""

    def _report_all_matched(self, ctx: FrameContext) -> bool:
        return False

    def _coast_report_frames(self, ctx: FrameContext) -> int:
        """A confirmed track unmatched for at most this many frames is reported on its
        prediction (``det_index`` None); 0: only matched tracks are reported."""
        return 0

    @abc.abstractmethod
    def _boxes(self, mean: np.ndarray) -> np.ndarray:
        """``[x1, y1, x2, y2]`` boxes of Kalman means ``[K, n]``."""

    def _track(self, ctx: FrameContext, row: int, rec: TrackRecord, box: np.ndarray) -> Track:
        return make_track(rec, box)

    # ------------------------------------------------------------------ the lifecycle, once

    def update(self, detections: Detections, frame: Frame | None = None,
               birth_hint: Optional[BirthHint] = None) -> list[Track]:
        """One frame. ``birth_hint``: where a lost person could be (tracking.birth_hint); a
        tracker with ``uses_birth_hint`` also starts tracks from the unmatched detections there."""
        validate_detections(detections, self.min_box_px)
        dt = self._clock.period(frame)
        self._frame_count += 1
        boxes = np.asarray(detections.boxes, dtype=np.float64)
        if self.box_convention.changes_boxes and len(boxes):
            # tracked and reported in the configured convention; the detections stay the detector's
            boxes = self.box_convention.apply(boxes, detections.keypoints)
        ctx = self._context(detections, boxes, dt)
        ctx.birth_hint = birth_hint
        self._advance(ctx)
        st = self._store
        pairs, unmatched = cascade(self._stages(ctx), len(st), len(ctx.boxes)) if len(st) \
            else (EMPTY_MATCHES, np.arange(len(ctx.boxes)))
        if len(pairs):
            self._correct(ctx, pairs[:, 0], pairs[:, 1])
            for ti, di in pairs:
                st.records[ti].mark_matched(detections, di)
                self._matched(ctx, int(ti), int(di))
        for r in st.records:
            r.confirmed = self._is_confirmed(ctx, r)
        max_age = self.max_age_frames(ctx)
        st.keep(np.array([not self._expired(r, max_age) for r in st.records], dtype=bool))
        self._birth(ctx, self._birth_rows(ctx, unmatched))
        for r in st.records:
            if r.confirmed and not r.id and self.ids_at_confirmation:
                r.id = self._take_id()
            r.state = TrackState.of(r)
        return self._report(ctx)

    def _advance(self, ctx: FrameContext) -> None:
        st = self._store
        if len(st):
            self._predict(ctx)
        for r in st.records:
            r.age += 1
            if r.time_since_update > 0:
                r.hit_streak = 0
            r.time_since_update += 1
            r.det_index = None
            r.embedding = None
        st.keep(np.isfinite(st.mean).all(axis=1))

    def _expired(self, r: TrackRecord, max_age: int) -> bool:
        if r.time_since_update == 0:
            return False
        return r.time_since_update > max_age or (self.drop_tentative_on_miss and not r.confirmed)

    def _take_id(self) -> int:
        i = self._next_id
        self._next_id += 1
        return i

    def _birth(self, ctx: FrameContext, rows: np.ndarray) -> None:
        if not len(rows):
            return
        mean, cov = self._initiate(ctx, rows)
        records = []
        for row in rows:
            rec = TrackRecord(id=0 if self.ids_at_confirmation else self._take_id())
            rec.take(ctx.detections, row)
            self._born(ctx, rec, int(row))
            records.append(rec)
        self._store.add(mean, cov, records)

    def _report(self, ctx: FrameContext) -> list[Track]:
        st = self._store
        everyone = self._report_all_matched(ctx)
        coast = self._coast_report_frames(ctx)
        boxes = self._boxes(st.mean)
        return [self._track(ctx, i, r, boxes[i]) for i, r in enumerate(st.records)
                if (r.time_since_update == 0 and (r.confirmed or everyone))
                or (r.confirmed and 0 < r.time_since_update <= coast)]
