"""Track-level evidence for a model re-identification: the one-class scores a candidate's
track collected while the target was lost, rather than its last few frames.

On real video the model scores a returning target's own track high in nearly every frame
from its first scored frame on, while a stranger's track flips between ~0 and ~1 (the
model has not seen this person and is unsure). A candidate is re-identified only when its
track has been scored at least ``track_min_frames`` times and a share of at least
``track_high_share`` of those scores were above ``delta_reid``: one run of high frames
after a low one does not make a stranger the target. The ledger is kept per generation
(a new selection starts over) and bounded (``cap`` tracks, the least recently scored go
first; tracker ids are never reused).

The appearance calibration is track-level too (``track_calibration``): the mean of the
candidate's calibration margins over its scored frames must reach ``calib_margin``. A
returning person's margin per frame scatters about its mean (on real video +-0.2), so a
per-frame test at the mean's level, asked in a row, passes by chance after a while rather
than telling people apart; the mean over the track asks the same question on less noise.
With ``confirm_during_evidence`` the ``confirm_frames`` streak (the frames in a row that
pass the per-frame checks) runs while the track's evidence accumulates: both are asked on
the frame that decides, rather than the streak starting only once the track's evidence is
complete (which asked for ``track_min_frames + confirm_frames - 1`` frames).

Nobody competes (``clear_candidate``): a track born inside the image (not at a border,
where newcomers walk in) after the target's last sighting, and scored above delta_reid in
every frame since while no other candidate was, needs only the ``confirm_frames`` streak:
its evidence covers its whole life (it was never low; no one else looked like the target),
so waiting ``track_min_frames`` adds nothing the share could refuse. A track that was ever
low, or shared a frame with another high candidate, waits for the full track-level evidence.
With ``clear_gate`` the short cut also needs the track born where the lost target could come
back out (:meth:`~edge_app.reid.evidence.Evidence.birth_in_gate`: the gate grown with the time
lost around its last sighting or its walk): a stranger who steps out from behind an occluder
elsewhere within walking reach, alone and scored high while the target is gone, has to earn
the full evidence.

Where the target left: when it was last seen at the image border (``exit_margin``) it may
have walked out, and the people who walk in there later are strangers the model has never
been trained against; without ``model_after_exit`` the model does not re-identify anyone
then (the target is "not re-identified" rather than a guess). No threads.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional


@dataclass
class TrackScores:
    """What the ledger keeps of one candidate track's scored frames."""
    scored: int = 0            # frames the model scored it
    high: int = 0              # of those, above delta_reid
    last_tick: int = 0         # the ledger's frame count when it was last scored (eviction order)
    margin_sum: float = 0.0    # calibration margins summed over the frames that had one
    margins: int = 0           # frames with a calibration margin
    shared_high: bool = False  # above delta_reid in a frame where another candidate was too


class ScoreLedger:
    """Per candidate track: scored frames and how many of them were above ``delta_reid``."""

    def __init__(self, ts, cap: int = 512):
        self.s = ts
        self.cap = cap
        self._n: dict[int, TrackScores] = {}
        self._tick = 0

    def add(self, scores: dict, margins: Optional[dict] = None) -> None:
        """One scored frame: ``scores`` track id -> probability (the candidates scored);
        ``margins`` track id -> calibration margin (None or absent: no descriptor)."""
        self._tick += 1
        high = [i for i, s in scores.items() if float(s) > self.s.delta_reid]
        for i, s in scores.items():
            rec = self._n.setdefault(i, TrackScores())
            rec.scored += 1
            rec.high += int(float(s) > self.s.delta_reid)
            rec.last_tick = self._tick
            rec.shared_high = rec.shared_high or (i in high and len(high) > 1)
            m = None if margins is None else margins.get(i)
            if m is not None:
                rec.margin_sum += float(m)
                rec.margins += 1
        if len(self._n) > self.cap:
            for i in sorted(self._n, key=lambda k: self._n[k].last_tick)[:len(self._n) - self.cap]:
                del self._n[i]

    def counts(self, track_id: int) -> tuple:
        """``(scored frames, frames above delta_reid)`` of ``track_id``."""
        n = self._n.get(track_id)
        return (0, 0) if n is None else (n.scored, n.high)

    def mean_margin(self, track_id: int) -> Optional[float]:
        """Mean calibration margin of ``track_id``'s scored frames (None: none had a descriptor)."""
        n = self._n.get(track_id)
        return None if n is None or not n.margins else n.margin_sum / n.margins

    def consistent(self, track_id: int) -> bool:
        """Whether the track's scores so far make it the target (module doc)."""
        n, high = self.counts(track_id)
        return n >= self.s.track_min_frames and high >= self.s.track_high_share * n - 1e-9

    def unanimous(self, track_id: int) -> bool:
        """Scored, above delta_reid in every scored frame, and never beside another candidate that was."""
        n = self._n.get(track_id)
        return n is not None and n.scored > 0 and n.high == n.scored and not n.shared_high


def singled_out(ledger: ScoreLedger, evidence, ts, track_id: int, birth) -> bool:
    """Whether nobody competes with ``track_id`` (``clear_candidate``): its track was born
    (``birth``: the linker's first sighting and whether it was at the border) inside the
    image after the target's last sighting, and the model scored it above delta_reid in
    every frame since, while no other candidate was (module doc)."""
    if not ts.clear_candidate or birth is None or evidence.last_t is None:
        return False
    sighting, at_border = birth
    if at_border or sighting[0] <= evidence.last_t or not ledger.unanimous(track_id):
        return False
    return not ts.clear_gate or evidence.birth_in_gate(sighting)


def model_objection(ledger: ScoreLedger, evidence, ts, track_id: int, image_shape, birth=None) -> Optional[str]:
    """Why the model may not re-identify ``track_id`` now on this track-level evidence
    (None: no objection); ``evidence``: the state machine's :class:`~edge_app.reid.evidence.Evidence`;
    ``birth``: the track's first sighting as the linker keeps it (:func:`singled_out`)."""
    if not ts.model_after_exit and evidence.left_view(image_shape, ts.exit_margin):
        return "left_view"
    if not ledger.consistent(track_id) and not singled_out(ledger, evidence, ts, track_id, birth):
        return "track_evidence"
    if ts.calibration and ts.track_calibration:
        m = ledger.mean_margin(track_id)
        if m is None or m < ts.calib_margin:
            return "track_appearance"
    return None


def ready(ledger: ScoreLedger, evidence, ts, streak: dict, passed: dict, image_shape, reject,
          births: Optional[dict] = None) -> list:
    """``[(score, track id)]`` of the candidates re-identified by the model this frame:
    ``passed`` (id -> score) passed this frame's checks and the ``confirm_frames`` streak
    (``streak``, updated in place), and their track-level evidence has no objection
    (``reject(why)`` counts the objections; ``births``: id -> the linker's first sighting). Without ``confirm_during_evidence`` an
    objection breaks the streak (the streak starts once the track's evidence is complete)."""
    objections = {}
    for i in passed:
        why = model_objection(ledger, evidence, ts, i, image_shape, (births or {}).get(i))
        if why is not None:
            objections[i] = why
            reject(why)
    counted = passed if ts.confirm_during_evidence else {i: s for i, s in passed.items() if i not in objections}
    new = {i: streak.get(i, 0) + 1 for i in counted}
    streak.clear()
    streak.update(new)
    return [(passed[i], i) for i, n in streak.items() if n >= ts.confirm_frames and i not in objections]
