"""Target state machine (OCBP steps 3 and 6): none -> tracking -> lost -> reidentified.

Per frame it decides what the workers get: while the target is visible, one training
sample (alternating the target as a positive and another visible person as a negative)
and every other visible id goes on the exclusion list; while it is lost, the ids to score
(all current tracks not excluded). A score that comes back makes a candidate the target
only when it is still a re-identification (the target is not back, the candidate is
visible and not excluded), it passes the evidence checks of edge_app.reid.evidence
(where the target can be after being lost t seconds; its appearance against everyone
else seen) and it stayed above ``delta_reid`` for ``confirm_frames`` scored frames: when
unsure, the target is not re-identified. Changing the target (``select``) starts a new
*generation*: memory, model and exclusion list start over, and results of older
generations are ignored. The exclusion list and the negative round robin stay bounded
(``max_excluded`` ids, least recently seen go first; only people in view take turns).
No threads here.
"""
from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from edge_app.reid.decision import ScoreLedger
from edge_app.reid.decision import ready as model_ready
from edge_app.reid.evidence import Evidence, TrackBox
from edge_app.reid.own_track import OwnTrackGuard
from edge_app.reid.settings import ReIDSettings
from edge_app.reid.target_link import TrackLinker

NONE, TRACKING, LOST, REIDENTIFIED = "none", "tracking", "lost", "reidentified"
LOG_MAX = 20000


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
    def __init__(self, settings: ReIDSettings, track_lifetime_s: float = 0.0):
        self.settings = settings
        # how long the tracker keeps an unmatched track (its max age): within that time after
        # the target was last seen its own track still lives, and a new track is one the
        # tracker, which has the target's motion and appearance, did not take for it
        self.track_lifetime_s = track_lifetime_s
        self._gate_shared: set = set()             # new tracks that shared the gate with another new track
        self._frame_dt: Optional[float] = None      # seconds since the last step (the tracker's frame)
        self._step_t: Optional[float] = None
        self.generation = 0
        self.state = NONE
        self.target_id: Optional[int] = None
        self.score: Optional[float] = None
        self._excluded: dict = {}        # id -> step it was last seen (bounded: max_excluded)
        self.streak: dict = {}
        self._next_positive = True
        self._negative_turn: dict = {}   # id -> frame it last gave a negative (round robin)
        self._frame = 0
        self._auto_done = settings.selection.mode == "none"
        self.reidentifications = 0
        self.evidence = Evidence(settings.target)
        self.t: Optional[float] = None
        self.last_seen_t: Optional[float] = None   # the target's last visible frame
        self.rejected: dict = {}                   # why candidates were not re-identified
        self.log = collections.deque(maxlen=LOG_MAX)  # (t, id, score, appearance margin, plausible)
        self.handovers = 0
        self._handover_streak: dict = {}           # new track id -> frames in a row it passed the gate
        self.linker = TrackLinker(settings.target, settings.target.max_excluded)
        self._own: set = set()                     # the target's track ids this generation
        self._link_streak: dict = {}               # linked track id -> frames in a row
        self.links = 0
        self.ledger = ScoreLedger(settings.target, settings.target.max_excluded)
        self.guard = OwnTrackGuard(settings.target, settings.target.max_excluded)
        self._image_shape = None

    @property
    def excluded(self) -> set:
        return set(self._excluded)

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
        self._excluded = {}
        self.streak = {}
        self._next_positive = True
        self._negative_turn = {}
        self.evidence = Evidence(self.settings.target)
        self.last_seen_t = None
        self.rejected = {}
        self._handover_streak = {}
        self._gate_shared = set()
        self.linker = TrackLinker(self.settings.target, self.settings.target.max_excluded)
        self._own = set() if track_id is None else {track_id}
        self._link_streak = {}
        self.ledger = ScoreLedger(self.settings.target, self.settings.target.max_excluded)
        self.guard = OwnTrackGuard(self.settings.target, self.settings.target.max_excluded)
        self.log.clear()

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
    def apply_scores(self, generation: int, scores: dict, tracks, descriptors=None,
                     t: Optional[float] = None) -> None:
        """Fold one re-ID result (track id -> probability) into the confirmation streaks.

        Only a re-identification counts: nothing happens when the target is back in
        ``tracks`` (a late result must not replace it); excluded or vanished candidates,
        and candidates the evidence rules out, are dropped. ``descriptors``: this frame's
        detection descriptors (rows = ``Track.det_index``) for the appearance check."""
        if t is not None:
            self.t = t
        if generation != self.generation or self.state != LOST:
            return
        if self.target_id in _visible(self.guard.mask(tracks)):
            return
        current = _visible(self.guard.scoring_view(tracks))   # a suspect own track is a candidate too
        ts = self.settings.target
        margins = {i: self.evidence.appearance_margin(current[i], descriptors) for i in scores if i in current}
        self.ledger.add({i: s for i, s in scores.items() if i in current}, margins)
        keep = {}
        for i, s in scores.items():
            if i in current:   # the evidence of every scored candidate (benches read it)
                self.log.append((self.t, i, float(s), margins[i], self.evidence.plausible(current[i], self.t)))
            why = None
            if s <= ts.delta_reid:
                why = "score"
            elif i not in current:
                why = "gone"
            elif ts.exclusion and i in self._excluded:
                why = "excluded"
            else:
                why = self.evidence.reject(current[i], descriptors, self.t, margins[i]) or \
                    ("occluder" if self.linker.born_occluder(i, self.evidence, self._image_shape, current[i].box)
                     else None)
            if why is None:
                keep[i] = s
            else:
                self.rejected[why] = self.rejected.get(why, 0) + 1
        ready = model_ready(self.ledger, self.evidence, ts, self.streak, keep, self._image_shape, self._reject,
                            self.linker.first)
        if ready:
            score, tid = max(ready)
            self.target_id, self.state, self.score = tid, REIDENTIFIED, float(score)
            self._own.add(tid)
            self.guard.adopt(tid, self._frame)
            self.streak = {}
            self.reidentifications += 1

    def step(self, tracks, image_shape, model_ready: bool, t: Optional[float] = None,
             descriptors=None, workers_ok: bool = True, boxes=None, camera_tracks=None) -> FramePlan:
        """Advance the state for this frame's tracks (at time ``t`` s, for the evidence
        checks; ``descriptors`` as in :meth:`apply_scores`); returns what to sample / score.
        ``workers_ok`` false (a re-ID worker is down): no re-identification of any kind.
        ``boxes``: this frame's detection boxes (a handover needs the new track alone among them).
        ``camera_tracks``: the same tracks with camera-frame positions when ``tracks`` carry map
        positions (the selection radius is a distance from the camera)."""
        self._frame += 1
        last = self._step_t
        self._frame_dt = None if t is None or last is None or t <= last else t - last
        self._step_t = t
        self.t = t
        self._image_shape = image_shape
        if not self._auto_done and self.state == NONE:
            self._auto_select(tracks if camera_tracks is None else camera_tracks, image_shape)
        plan = FramePlan(self.generation)
        if self.target_id is None:
            return plan
        # the target's own track matched onto someone else hidden nearby is no sighting of the target
        tracks = self.guard.screen(tracks, t, self._frame, self.target_id, self.evidence, self._own,
                                   self.track_lifetime_s)
        vis = _visible(tracks)
        if self.guard.jumped and self.state in (TRACKING, REIDENTIFIED):
            self.state, self.score, self.streak = LOST, None, {}   # a loss, not a stranger followed
            self._reject("own_track_jump")
        self._touch_excluded(tracks)
        self.linker.observe(vis, t, image_shape)
        if self.target_id in vis:
            if self.state == LOST:   # the same id back: the tracker kept it through the gap
                self.state = TRACKING
            others = [i for i in vis if i != self.target_id]
            for i in others:
                self._excluded[i] = self._frame
            self._bound_excluded()
            self.evidence.observe(vis[self.target_id], [vis[i] for i in others], descriptors, t)
            self.last_seen_t = t
            plan.sample = self._pick_sample(others)
            return plan
        if self.state in (TRACKING, REIDENTIFIED):
            grace = self.settings.target.lost_after_s
            if t is not None and self.last_seen_t is not None and t - self.last_seen_t <= grace + 1e-9:
                self._motion_in_grace(vis, t, descriptors, boxes, image_shape, workers_ok)
                return plan          # a missed detection or two: still the target, not measured
            self.state, self.score, self.streak = LOST, None, {}
        candidates = sorted(i for i in vis if not (self.settings.target.exclusion and i in self._excluded))
        if workers_ok and (self._handover(vis, candidates, t, descriptors, boxes, image_shape)
                           or self._link(vis, t, descriptors, image_shape)):
            return plan
        if model_ready:
            plan.candidates = candidates + self.guard.candidates(self.target_id)
        return plan

    def _motion_in_grace(self, vis: dict, t, descriptors, boxes, image_shape, workers_ok: bool) -> bool:
        """During the grace (``lost_after_s``) the tracker still keeps the target's track, so
        only a new track that clearly looks like the target (the appearance overrule) can be
        handed it or linked; with ``motion_in_grace`` that happens at once rather than after
        the grace. Without calibration (no descriptors) nothing could pass: not tried."""
        ts = self.settings.target
        if not (ts.motion_in_grace and workers_ok and ts.calibration and ts.appearance_overrule):
            return False
        candidates = sorted(i for i in vis if not (ts.exclusion and i in self._excluded))
        return self._handover(vis, candidates, t, descriptors, boxes, image_shape) or \
            self._link(vis, t, descriptors, image_shape)

    def _handover(self, vis: dict, candidates: list, t, descriptors, boxes=None, image_shape=None) -> bool:
        """Within ``handover_s`` of the target's track ending, a new track is the target
        (the tracker replaced its id; no model needed) when, in ``handover_frames`` frames
        (a frame where the gate holds nobody does not break the run), it is the only track
        inside the target's predicted gate that is not on the exclusion list (and never shared
        it with another such track), the target was seen in ``motion_min_sightings`` frames and
        not last seen at the image border (``exit_margin``), no detection that no track reports
        is there (a newcomer), its own velocity is within ``handover_heading_error_mps`` of the
        target's, and, with calibration on, its appearance is not nearer anyone else seen by
        more than ``-handover_margin``. Three more objections stand unless its appearance is
        *clearly* the target's (calibration on, nearer the target's gallery than anyone else's by
        ``handover_close_margin``; without descriptors they always stand): the target's own
        track has not outlived the tracker's ``track_lifetime_s`` (the tracker kept it and did not
        match it to the new track), an excluded track (a person known not to be the target)
        stands within ``handover_clearance_m`` as near the prediction, or someone else hidden
        since before its birth could be it (:meth:`TrackLinker.competitor`)."""
        ts = self.settings.target
        if not (ts.handover_s > 0 and t is not None and self.last_seen_t is not None
                and t - self.last_seen_t <= ts.handover_s):
            return False
        if len(self.evidence.history) < ts.motion_min_sightings:
            self._reject("handover_seen_once")    # no velocity to predict with
            return False
        overrule = ts.calibration and ts.appearance_overrule
        alive = t - self.last_seen_t < self.track_lifetime_s
        if alive and not overrule:
            self._reject("handover_track_alive")  # the tracker did not give the target's track to it
            return False
        if self.evidence.left_view(image_shape, ts.exit_margin):
            self._reject("handover_left_view")   # a newcomer walks in where the target walked out
            return False
        tid, crowded = self._handover_candidate(vis, candidates, t, boxes)
        if tid is None:
            if crowded is not None:               # the checks failed (not just an empty gate)
                self._handover_streak = {}
            return False
        why = self._handover_objection(tid, vis[tid], descriptors, crowded, alive, overrule)
        if why is not None:
            self._reject(why)
            self._handover_streak = {}
            return False
        n = self._handover_streak.get(tid, 0) + 1
        self._handover_streak = {tid: n}
        if n < ts.handover_frames:
            return False
        self._switch(tid)
        self.handovers += 1
        return True

    def _handover_objection(self, tid: int, cand, descriptors, crowded, alive: bool, overrule: bool) -> Optional[str]:
        """Why the gate's one candidate ``cand`` (track ``tid``) is not handed the target now
        (None: no objection); the rules of :meth:`_handover`'s doc after the gate itself."""
        ts = self.settings.target
        m = self.evidence.appearance_margin(cand, descriptors) if ts.calibration else None
        close = m is not None and m >= ts.handover_close_margin   # clearly nearer the target than anyone seen
        looks = overrule and close
        heading = self.evidence.heading_error(cand, self._frame_dt)
        if self.linker.born_occluder(tid, self.evidence, self._image_shape, cand.box):
            return "handover_occluder"          # much larger: nearer the camera, the one who hid the target
        if not looks and self.linker.competitor(tid, self._own, self.track_lifetime_s + max(ts.link_s, ts.handover_s)):
            return "handover_competitor"        # someone else hidden near its birth could be the new track
        if heading is not None and heading > ts.handover_heading_error_mps:
            return "handover_heading"           # it walks another way than the target did
        if ts.calibration and (m is None or m < ts.handover_margin):
            return "handover_appearance"
        if crowded and not close:
            return "handover_ambiguous"
        if alive and not looks:                 # the tracker kept the target's track and did not match it
            return "handover_track_alive"
        return None

    def _switch(self, tid: int) -> None:
        """A motion re-identification (no model score)."""
        self.target_id, self.state, self.score = tid, REIDENTIFIED, None
        self.streak, self._handover_streak, self._link_streak = {}, {}, {}
        self._own.add(tid)
        self.reidentifications += 1

    def _link(self, vis: dict, t, descriptors, image_shape) -> bool:
        """The tracklet link (edge_app.reid.target_link): once the tracker has dropped the
        target's track (``track_lifetime_s`` after the last sighting) and for ``link_s`` more,
        the one new track born within the target's reach, with nobody else who could be it,
        is the target after ``handover_frames`` frames in a row (and, with calibration, its
        appearance nearer the target's gallery than anyone else's by ``link_margin``). With
        calibration and ``appearance_overrule``, tracks born while the tracker still kept the target's track count too,
        from the loss on (candidates and blockers), and such a one is linked only when its
        appearance is nearer the target's gallery than anyone else's by ``handover_close_margin``
        (it overrules the tracker, which did not match it to the target's track)."""
        ts = self.settings.target
        if (ts.link_s <= 0 or t is None or self.last_seen_t is None
                or len(self.evidence.history) < max(ts.motion_min_sightings, 1)):
            return False
        gap = t - self.last_seen_t
        # with the appearance guard, births while the target's own track lived count too (below)
        alive_s = 0.0 if ts.calibration and ts.appearance_overrule else self.track_lifetime_s
        if gap < alive_s or gap > self.track_lifetime_s + ts.link_s:
            return False
        if self.evidence.left_view(image_shape, ts.exit_margin):
            return False
        excluded = set(self._excluded) if ts.exclusion else set()
        tid, why = self.linker.candidate(self.evidence.history[-1], self._own, excluded,
                                         self.track_lifetime_s + ts.link_s, alive_s)
        if tid is not None and tid in vis and self.linker.born_occluder(tid, self.evidence, image_shape, vis[tid].box):
            tid, why = None, "link_occluder"   # much larger: nearer the camera, the one who hid the target
        if tid is None or tid not in vis:
            if why is not None:
                self._reject(why)
                self._link_streak = {}
            return False
        if ts.calibration:
            m = self.evidence.appearance_margin(vis[tid], descriptors)
            # born while the tracker kept the target's track and did not match it: clearly nearer the target
            early = self.linker.first[tid][0][0] - self.last_seen_t < self.track_lifetime_s
            if m is None or m < (ts.handover_close_margin if early else ts.link_margin):
                self._reject("link_appearance")
                self._link_streak = {}
                return False
        n = self._link_streak.get(tid, 0) + 1
        self._link_streak = {tid: n}
        if n < ts.handover_frames:
            return False
        self._switch(tid)
        self.links += 1
        return True

    def _handover_candidate(self, vis: dict, candidates: list, t, boxes) -> tuple:
        """``(new track id, crowded)`` for the one new track the gate holds this frame
        (crowded: an excluded track stands within ``handover_clearance_m`` of it);
        ``(None, None)`` when the gate holds no one, ``(None, True)`` when it is ambiguous."""
        ev, ts = self.evidence, self.settings.target
        radius = ev.gate_radius(t)
        near = {i: d for i, tr in vis.items() if (d := ev.gate_distance(tr, t)) is not None and d <= radius}
        free = [i for i in near if i in candidates]
        if len(free) > 1:
            self._gate_shared.update(free)      # either could be the target: neither ever is handed it
        if len(free) > 1 or (free and free[0] in self._gate_shared):
            self._reject("handover_ambiguous")
            return None, True
        if boxes is not None:   # detections no track reports yet (a new track is tentative) count too
            reported = {tr.det_index for tr in vis.values()}
            if any(ev.predicted_gate(TrackBox(b), t) for k, b in enumerate(boxes) if k not in reported):
                self._reject("handover_ambiguous")
                return None, True
        if not free:
            return None, None
        tid = free[0]
        return tid, any(d < near[tid] + ts.handover_clearance_m for i, d in near.items() if i != tid)

    def _reject(self, why: str) -> None:
        self.rejected[why] = self.rejected.get(why, 0) + 1

    def _touch_excluded(self, tracks) -> None:
        for t in tracks:
            if t.id in self._excluded:
                self._excluded[t.id] = self._frame

    def _bound_excluded(self) -> None:
        """Tracker ids are never reused: the least recently seen excluded ids go first."""
        cap = self.settings.target.max_excluded
        if len(self._excluded) > cap:
            for i in sorted(self._excluded, key=self._excluded.get)[:len(self._excluded) - cap]:
                del self._excluded[i]

    def _pick_sample(self, others: list) -> tuple:
        """Alternate target / another person; negatives round-robin, longest-unsampled first
        (only people in view keep a turn, so the round robin stays as small as the scene)."""
        positive = self._next_positive or not others
        self._next_positive = not positive
        self._negative_turn = {i: f for i, f in self._negative_turn.items() if i in others}
        if positive:
            return (self.target_id, True)
        pick = min(others, key=lambda i: (self._negative_turn.get(i, -1), i))
        self._negative_turn[pick] = self._frame
        return (pick, False)
