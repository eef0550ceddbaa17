"""The perception core: one frame in, one :class:`FrameResult` out, no threads, no clock.

``Perception.step(frame)`` runs detect -> (positions) -> (embed) -> track -> groups ->
target on the components it is given (the tracker gets the target stage's birth hint of the
previous frame's state: :func:`track_frame`); each is a Protocol below, so a test or a bench can
pass fakes or the real models alike. It times each stage through ``timer`` (a context
manager factory, ``timer("detect")``; the runtime's Stopwatch) and reads the robot pose
for the target through ``pose_for(frame) -> (pose, stale)``; both default to nothing.
Detections are never changed in place: positions and descriptors are new Detections
(``with_positions``, ``with_embeddings``). The scheduler around it (threads, pacing,
outputs, control) is :mod:`edge_app.runtime.pipeline`.
"""
from __future__ import annotations

import contextlib
from typing import Any, Callable, Optional, Protocol, Sequence

import numpy as np

from edge_app.types import Detections, Frame, FrameResult, Group, TargetState, Track


class Detector(Protocol):
    def detect(self, bgr: np.ndarray, frame_index: int) -> Detections: ...


class Embedder(Protocol):
    def embed(self, bgr: np.ndarray, boxes: np.ndarray,
              want_maps: bool = False) -> tuple[Optional[np.ndarray], Optional[np.ndarray]]: ...


class Tracker(Protocol):
    def update(self, detections: Detections, frame: Optional[Frame] = None) -> list[Track]: ...


class Groups(Protocol):
    def update(self, tracks: Sequence[Track], image_size: tuple, frame: Frame,
               descriptors: Optional[np.ndarray]) -> tuple[list[Group], dict, bool]: ...


class Target(Protocol):
    def update(self, frame: Frame, tracks: Sequence[Track], feature_maps=None, robot_pose=None,
               pose_stale: bool = False, descriptors=None, boxes=None) -> TargetState: ...


def track_frame(tracker: Tracker, det: Detections, frame: Frame, target: Optional[Target] = None) -> list[Track]:
    """The tracker's update of ``frame``, given the target stage's birth hint (where a missing
    target could be, from its state after the previous frame) when the tracker uses one and
    the target stage gives one (edge_app.reid.birth_hint). The replays call this too."""
    hint = None
    if target is not None and getattr(tracker, "uses_birth_hint", False) and hasattr(target, "birth_hint"):
        hint = target.birth_hint(frame.t, None if frame.bgr is None else frame.bgr.shape)
    return tracker.update(det, frame) if hint is None else tracker.update(det, frame, birth_hint=hint)


def _no_timer(stage: str):
    return contextlib.nullcontext()


class Perception:
    """``step(frame) -> FrameResult``; ``dropped_detections`` counts the people dropped for
    bad boxes or boxes without pixels (``sanitize`` given)."""

    def __init__(self, detector: Detector, embedder: Optional[Embedder] = None,
                 tracker: Optional[Tracker] = None, groups: Optional[Groups] = None,
                 target: Optional[Target] = None, positions: Optional[Callable] = None,
                 sanitize: Optional[Callable] = None, want_maps: bool = False,
                 timer: Callable[[str], Any] = _no_timer,
                 pose_for: Optional[Callable[[Frame], tuple[Any, bool]]] = None):
        self.detector, self.embedder, self.tracker = detector, embedder, tracker
        self.groups, self.target = groups, target
        self.positions, self.sanitize, self.want_maps = positions, sanitize, want_maps
        self.timer = timer
        self.pose_for = pose_for or (lambda frame: (None, False))
        self.dropped_detections = 0

    def step(self, frame: Frame) -> FrameResult:
        det, maps = self._detect(frame)
        tracks = None
        if self.tracker is not None:
            with self.timer("track"):
                tracks = track_frame(self.tracker, det, frame, self.target)
        groups, person_group, crowded = [], {}, False
        if self.groups is not None and tracks is not None:
            with self.timer("groups"):
                h, w = frame.bgr.shape[:2]
                groups, person_group, crowded = self.groups.update(tracks, (w, h), frame, det.embeddings)
        target = TargetState()
        if self.target is not None and tracks is not None:
            with self.timer("target"):
                pose, stale = self.pose_for(frame)
                target = self.target.update(frame, tracks, feature_maps=maps, robot_pose=pose,
                                            pose_stale=stale, descriptors=det.embeddings,
                                            boxes=det.boxes)
        return FrameResult(frame=frame.index, t=frame.t, detections=det, tracks=tracks,
                           groups=groups, person_group=person_group, crowded=crowded,
                           target=target)

    def _detect(self, frame: Frame) -> tuple[Detections, Optional[np.ndarray]]:
        """Detections of ``frame`` with positions and descriptors, and the feature maps."""
        with self.timer("detect"):
            det = self.detector.detect(frame.bgr, frame.index)
            if self.sanitize is not None:
                det, n_bad = self.sanitize(det)   # NaN/inf/empty boxes: dropped and counted
                self.dropped_detections += n_bad
            if self.positions is not None and frame.depth is not None and frame.intrinsics is not None:
                det = det.with_positions(self.positions(det, frame.depth, frame.intrinsics))
        maps = None
        if self.embedder is not None:
            with self.timer("embed"):
                desc, maps = self.embedder.embed(frame.bgr, det.boxes, want_maps=self.want_maps)
                det = det.with_embeddings(desc)
                if self.sanitize is not None and desc is not None and not np.isfinite(desc).all():
                    # a box with no pixels in the image has no descriptor: drop that person
                    keep = np.isfinite(desc).all(axis=1)
                    self.dropped_detections += int((~keep).sum())
                    det = det.subset(keep)
                    maps = None if maps is None else maps[keep]
        return det, maps
