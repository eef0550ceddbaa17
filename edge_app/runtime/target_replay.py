"""One identity's run of the target protocol, replayed from a sequence's perception.

The perception of each loop frame (detections, descriptors, feature maps) is what the
live loop computes; here it goes through a fresh tracker and the live target stage
(``runtime.reid_workers.TargetReID`` without threads), frame by frame. The workers'
schedule is fixed so two runs give the same figures: after each frame the trainer takes
the frame's sample and runs its pending steps, at most ``max_train_hz / rate_hz``, and
the scorer scores the frame's candidates; the result is applied at the next frame (a
live result that took less than one loop period, 200 ms at 5 Hz; the bench measures
re-ID of 10 candidates well below that).

The target is selected at the person's first sighting: the first loop frame where the
one-to-one match (Hungarian, IoU >= 0.5) of the reported tracks to the frame's gt people
gives the person a track that was no one else's before (:func:`selection_track`).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from edge_app.eval.target_seq import FrameOutcome, match_boxes, selection_track
from edge_app.types import Detections, Frame


def _detections(p: dict) -> Detections:
    return Detections(p["boxes"], p["scores"], p["keypoints"], None, p["embeddings"], p["frame"])


class _VideoImages:
    """The video's frames by index, read forward once (for a tracker that reads the image)."""

    def __init__(self, video):
        import cv2
        self.cap = cv2.VideoCapture(str(video))
        if not self.cap.isOpened():
            raise FileNotFoundError(f"{video}: OpenCV cannot open this video")
        self.k = -1

    def get(self, index: int) -> np.ndarray:
        while self.k < index:
            ok, bgr = self.cap.read()
            if not ok:
                raise ValueError(f"video ended at frame {self.k + 1}; the replay needs frame {index}")
            self.k += 1
        return bgr

    def close(self):
        self.cap.release()


class _Tracking:
    """The tracker over the perception, one loop frame at a time, given the video's image
    where it reads it (the colour part), as the live loop runs it."""

    def __init__(self, cfg, fps: float, video=None):
        from edge_app.tracking import make_tracker

        self.tracker = make_tracker(cfg.tracking)
        self.fps = fps
        self.images = _VideoImages(video) if video is not None and getattr(self.tracker, "reads_image", False) \
            else None

    def step(self, p: dict, target=None) -> list:
        """The reported tracks of perception frame ``p`` (``target``: the stage whose birth
        hint the tracker gets, as ``Perception.step`` gives it)."""
        from edge_app.runtime.perception import track_frame

        bgr = np.zeros(tuple(p["shape"]), np.uint8) if self.images is None else self.images.get(p["frame"])
        return list(track_frame(self.tracker, _detections(p), Frame(index=p["frame"], t=p["frame"] / self.fps,
                                                                    bgr=bgr), target))

    def close(self):
        if self.images is not None:
            self.images.close()


def tracks_depend_on_target(cfg) -> bool:
    """Whether the tracker's tracks depend on the target stage (its birth hint acts: the
    rule is on and the tracker uses a hint). Then no run of the tracker can be shared across
    identities or target settings."""
    from edge_app.tracking import make_tracker

    return bool(cfg.reid.enabled and cfg.reid.target.birth_hint
                and getattr(make_tracker(cfg.tracking), "uses_birth_hint", False))


def track_sequence(perceived: list, fps: float, cfg, video=None) -> list:
    """The tracker's reported tracks per loop frame without a target (no birth hint). Where
    the tracks do not depend on the target (:func:`tracks_depend_on_target` false), one run
    serves every identity and every target setting of a sequence: :func:`replay_identity`'s
    ``tracked``."""
    run = _Tracking(cfg, fps, video)
    out = [run.step(p) for p in perceived]
    run.close()
    return out


def replay_identity(perceived: list, gt: dict, pid: int, fps: float, cfg, video=None,
                    tracked: list | None = None) -> tuple:
    """``(outcomes, extra)``: a :class:`FrameOutcome` per loop frame, and the selection
    frame / track id plus the target stage's counters. ``video``: the sequence's video, read
    only when the tracker reads the image (the appearance tracker's colour part).
    ``tracked``: :func:`track_sequence`'s output for these frames and this tracker setting
    (else the tracker runs here, frame by frame before the target stage, with its birth hint;
    refused where the tracks depend on the target)."""
    from edge_app.runtime.reid_workers import TargetReID

    if cfg.reid.selection.mode != "none":   # the protocol selects the person (a profile may pick one at start)
        cfg = replace(cfg, reid=replace(cfg.reid, selection=replace(cfg.reid.selection, mode="none")))
    if tracked is not None and tracks_depend_on_target(cfg):
        raise ValueError("tracked: shared tracks given, but the tracker takes this target's birth hint "
                         "(reid.target.birth_hint): its tracks must be computed per identity")
    if tracked is not None and len(tracked) != len(perceived):
        raise ValueError(f"tracked has {len(tracked)} frames, the perception {len(perceived)}")
    live = _Tracking(cfg, fps, video) if tracked is None else None
    reid = TargetReID(cfg, embedder=None, start=False)
    outcomes, selected, who, owners = [], None, {}, {}
    prev_reids = 0
    blank = None
    for k, p in enumerate(perceived):
        shape = tuple(p["shape"])
        if blank is None or blank.shape != shape:
            blank = np.zeros(shape, np.uint8)  # the stage reads the image shape only (maps are given)
        frame = Frame(index=p["frame"], t=p["frame"] / fps, bgr=blank)
        tracks = tracked[k] if live is None else live.step(p, reid)   # the live loop: tracker, then target
        g = gt.get(p["frame"] + 1, {})
        for tid, gid in match_boxes({t.id: np.asarray(t.box, np.float64) for t in tracks}, g).items():
            who[(frame.t, tid)] = gid
            owners.setdefault(tid, gid)
        if selected is None:
            tid = selection_track(g, pid, tracks, owners)
            if tid is not None:
                reid._last_tracks = list(tracks)
                reid.select(tid)
                selected = (p["frame"] + 1, tid)
        state = reid.update(frame, tracks, feature_maps=p["maps"], descriptors=p["embeddings"], boxes=p["boxes"])
        reid.run_workers_once()
        m = reid.machine
        reided = m.reidentifications > prev_reids
        prev_reids = m.reidentifications
        outcomes.append(FrameOutcome(
            frame=p["frame"], t=frame.t, state=state.state, target_id=state.id, score=state.score,
            tracks={t.id: np.asarray(t.box, np.float64) for t in tracks},
            detections=[np.asarray(b, np.float64) for b in p["boxes"]],
            reidentified=reided, measured=state.measured, excluded=frozenset(m.excluded)))
    st = reid.stats()
    extra = {"selected_gt_frame": None if selected is None else selected[0],
             "selected_track": None if selected is None else selected[1],
             "train_steps": st["train_status"]["steps"], "rejected": dict(reid.machine.rejected),
             "handovers": reid.machine.handovers,
             # every scored candidate: t, the gt person it is (0: nobody), score, appearance margin, plausible
             "evidence": [[round(t, 3), who.get((t, i), 0), round(sc, 4), None if mg is None else round(mg, 4), pl]
                          for t, i, sc, mg, pl in reid.machine.log]}
    reid.close(0.0)
    if live is not None:
        live.close()
    return outcomes, extra
