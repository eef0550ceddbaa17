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

Where the target left: when it was last seen at the image border (``exit_margin``) it may
have walked out, and the people who walk in there later are strangers the model has never
been trained against; without ``model_after_exit`` the model does not re-identify anyone
then (the target is "not re-identified" rather than a guess). No threads.
"""
from __future__ import annotations

from typing import Optional


class ScoreLedger:
    """Per candidate track: scored frames and how many of them were above ``delta_reid``."""

    def __init__(self, ts, cap: int = 512):
        self.s = ts
        self.cap = cap
        self._n: dict = {}       # id -> [scored frames, frames above delta_reid, last update]
        self._tick = 0

    def add(self, scores: dict) -> None:
        """One scored frame: ``scores`` track id -> probability (the candidates scored)."""
        self._tick += 1
        for i, s in scores.items():
            rec = self._n.setdefault(i, [0, 0, 0])
            rec[0] += 1
            rec[1] += int(float(s) > self.s.delta_reid)
            rec[2] = self._tick
        if len(self._n) > self.cap:
            for i in sorted(self._n, key=lambda k: self._n[k][2])[:len(self._n) - self.cap]:
                del self._n[i]

    def counts(self, track_id: int) -> tuple:
        """``(scored frames, frames above delta_reid)`` of ``track_id``."""
        n = self._n.get(track_id)
        return (0, 0) if n is None else (n[0], n[1])

    def consistent(self, track_id: int) -> bool:
        """Whether the track's scores so far make it the target (module doc)."""
        n, high = self.counts(track_id)
        return n >= self.s.track_min_frames and high >= self.s.track_high_share * n - 1e-9


def model_objection(ledger: ScoreLedger, evidence, ts, track_id: int, image_shape) -> Optional[str]:
    """Why the model may not re-identify ``track_id`` now on this track-level evidence
    (None: no objection); ``evidence``: the state machine's :class:`~edge_app.reid.evidence.Evidence`."""
    if not ts.model_after_exit and evidence.left_view(image_shape, ts.exit_margin):
        return "left_view"
    if not ledger.consistent(track_id):
        return "track_evidence"
    return None
