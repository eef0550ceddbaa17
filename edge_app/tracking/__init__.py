"""Person trackers behind one interface, chosen by ``tracking.tracker``.

``make_tracker(settings)`` builds one; every tracker numbers its own ids from 1 and has
``update(detections, frame=None) -> list[Track]`` and ``reset()``. Bad boxes raise
:class:`InvalidDetectionsError` naming the frame; the service path calls
:func:`sanitize_detections` first to drop and count them instead.
"""
from __future__ import annotations

from typing import Optional, Protocol, runtime_checkable

from edge_app.tracking.appearance import AppearanceTracker
from edge_app.tracking.boxes import BoxConvention
from edge_app.tracking.bytetrack import ByteTracker
from edge_app.tracking.depth_sort import DepthSortTracker
from edge_app.tracking.settings import TrackingSettings
from edge_app.tracking.sort import SortTracker
from edge_app.tracking.validation import InvalidDetectionsError, sanitize_detections, validate_detections
from edge_app.types import Detections, Frame, Track

TRACKERS = {"sort": (SortTracker, "sort"), "bytetrack": (ByteTracker, "bytetrack"),
            "depth_sort": (DepthSortTracker, "depth_sort"), "appearance": (AppearanceTracker, "appearance")}


@runtime_checkable
class Tracker(Protocol):
    name: str

    def update(self, detections: Detections, frame: Optional[Frame] = None) -> list[Track]: ...

    def reset(self) -> None: ...


def make_tracker(settings: Optional[TrackingSettings] = None) -> Tracker:
    """The tracker named by ``settings.tracker``, configured from its section."""
    settings = settings or TrackingSettings()
    try:
        cls, section = TRACKERS[settings.tracker]
    except KeyError:
        raise ValueError(f"tracking.tracker: unknown tracker {settings.tracker!r} "
                         f"(known: {', '.join(TRACKERS)})") from None
    tracker = cls(getattr(settings, section), min_box_px=settings.min_box_px)
    tracker.box_convention = BoxConvention(settings.box_centre, settings.box_keypoint_conf, settings.box_width_scale)
    return tracker


__all__ = ["Tracker", "make_tracker", "TRACKERS", "InvalidDetectionsError", "sanitize_detections",
           "validate_detections", "SortTracker", "ByteTracker", "DepthSortTracker", "AppearanceTracker"]
