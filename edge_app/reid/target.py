"""Target state machine (OCBP steps 3 and 6): none -> tracking -> lost -> reidentified.

Per frame it decides what the workers get: while the target is visible, one training
sample (alternating the target as a positive and another visible person as a negative)
and every other visible id goes on the exclusion list; while it is lost, the ids to score
(all current tracks not excluded). Scores that come back make a candidate the target
after ``confirm_frames`` consecutive scored frames above ``delta_reid``. Changing the
target (``select``) starts a new *generation*: memory, model and exclusion list start
over, and results of older generations are ignored. No threads here.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from edge_app.reid.settings import ReIDSettings

NONE, TRACKING, LOST, REIDENTIFIED = "none", "tracking", "lost", "reidentified"


class TargetSelectionError(ValueError):
    """The requested target does not exist (the service keeps running)."""


@dataclass
class FramePlan:
    """What the workers should get this frame."""

    generation: int
    sample: Optional[tuple] = None          # (track id, positive)
    candidates: list = field(default_factory=list)  # track ids to score


def _visible(tracks) -> dict:
    """Tracks matched to a detection this frame, by id. Every track a tracker reports
    counts: its reporting rule decides who is a person (SORT also reports unconfirmed
    tracks during the first ``min_hits`` frames of a run, so a target can be chosen at once)."""
    return {t.id: t for t in tracks if t.det_index is not None}


class TargetStateMachine:
    def __init__(self, settings: ReIDSettings):
        self.settings = settings
        self.generation = 0
        self.state = NONE
        self.target_id: Optional[int] = None
        self.score: Optional[float] = None
        self.excluded: set = set()
        self.streak: dict = {}
        self._next_positive = True
        self._negative_turn: dict = {}   # id -> frame it last gave a negative (round robin)
        self._frame = 0
        self._auto_done = settings.selection.mode == "none"
        self.reidentifications = 0

    # ------------------------------------------------------------- selection
    def select(self, track_id: Optional[int], tracks) -> None:
        """Make ``track_id`` the target (None: no target). Raises TargetSelectionError
        when no current track has that id; the state is then unchanged."""
        if track_id is not None:
            ids = sorted(t.id for t in tracks)
            if track_id not in ids:
                raise TargetSelectionError(
                    f"target id {track_id} is not a current track (current ids: {ids or 'none'})")
        self._auto_done = True
        self._reset(track_id)

    def _reset(self, track_id: Optional[int]) -> None:
        self.generation += 1
        self.target_id = track_id
        self.state = NONE if track_id is None else TRACKING
        self.score = None
        self.excluded = set()
        self.streak = {}
        self._next_positive = True
        self._negative_turn = {}

    def _auto_select(self, tracks, image_shape) -> None:
        sel = self.settings.selection
        vis = _visible(tracks)
        if sel.mode == "id":
            if sel.track_id in vis:
                self._auto_done = True
                self._reset(sel.track_id)
            return
        h, w = image_shape[:2]
        best, best_d = None, np.inf
        for t in vis.values():
            xyz = None if t.xyz is None else np.asarray(t.xyz, np.float64)
            if xyz is not None and np.all(np.isfinite(xyz)):
                if np.linalg.norm(xyz) > sel.radius_m:
                    continue
            elif sel.require_depth:
                continue
            cx, cy = (t.box[0] + t.box[2]) / 2.0, (t.box[1] + t.box[3]) / 2.0
            d = np.hypot(cx - w / 2.0, cy - h / 2.0)
            if d < best_d:
                best, best_d = t.id, d
        if best is not None:
            self._auto_done = True
            self._reset(best)

    # ------------------------------------------------------------- per frame
    def apply_scores(self, generation: int, scores: dict, tracks) -> None:
        """Fold one re-ID result (track id -> probability) into the confirmation streaks."""
        if generation != self.generation or self.state != LOST:
            return
        delta = self.settings.target.delta_reid
        self.streak = {i: self.streak.get(i, 0) + 1 for i, s in scores.items() if s > delta}
        current = _visible(tracks)
        ready = [(scores[i], i) for i, n in self.streak.items()
                 if n >= self.settings.target.confirm_frames and i in current]
        if ready:
            score, tid = max(ready)
            self.target_id, self.state, self.score = tid, REIDENTIFIED, float(score)
            self.streak = {}
            self.reidentifications += 1

    def step(self, tracks, image_shape, model_ready: bool) -> FramePlan:
        """Advance the state for this frame's tracks; returns what to sample / score."""
        self._frame += 1
        if not self._auto_done and self.state == NONE:
            self._auto_select(tracks, image_shape)
        plan = FramePlan(self.generation)
        if self.target_id is None:
            return plan
        vis = _visible(tracks)
        if self.state in (TRACKING, REIDENTIFIED):
            if self.target_id not in vis:
                self.state, self.score, self.streak = LOST, None, {}
            else:
                others = [i for i in vis if i != self.target_id]
                self.excluded.update(others)
                plan.sample = self._pick_sample(others)
                return plan
        # LOST: the same id coming back means the tracker kept it through the gap.
        if self.target_id in vis:
            self.state = TRACKING
            plan.sample = self._pick_sample([i for i in vis if i != self.target_id])
            return plan
        if model_ready:
            plan.candidates = sorted(i for i in vis if not (self.settings.target.exclusion and i in self.excluded))
        return plan

    def _pick_sample(self, others: list) -> tuple:
        """Alternate target / another person; negatives round-robin, longest-unsampled first."""
        positive = self._next_positive or not others
        self._next_positive = not positive
        if positive:
            return (self.target_id, True)
        pick = min(others, key=lambda i: (self._negative_turn.get(i, -1), i))
        self._negative_turn[pick] = self._frame
        return (pick, False)
