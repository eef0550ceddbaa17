"""The box convention the trackers track and report in (``tracking.box_*``, unit tier): a box
centred on the person's confident keypoints and scaled in width, on made boxes."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from edge_app.tracking import make_tracker
from edge_app.tracking.boxes import BoxConvention
from edge_app.tracking.settings import TrackingSettings
from edge_app.types import Detections, Frame


def person(kx, conf=0.9, n=17):
    """17 keypoints at x ``kx`` (confidence ``conf``), the left wrist at x 0 with confidence 0.1."""
    k = np.tile([kx, 50.0, conf], (n, 1)).astype(np.float32)
    k[9] = [0.0, 50.0, 0.1]
    return k


def test_keypoint_centre_and_width_scale_on_a_made_box():
    boxes = np.array([[40.0, 20.0, 60.0, 80.0]])
    kpts = person(54.0)[None]
    assert BoxConvention().apply(boxes, kpts) == pytest.approx(boxes)          # the default changes nothing
    centred = BoxConvention(centre="keypoints").apply(boxes, kpts)
    assert centred == pytest.approx(np.array([[44.0, 20.0, 64.0, 80.0]]))    # the wrist under 0.5 not counted
    both = BoxConvention(centre="keypoints", width_scale=0.9).apply(boxes, kpts)
    assert both == pytest.approx(np.array([[45.0, 20.0, 63.0, 80.0]]))
    narrow = BoxConvention(width_scale=0.5).apply(boxes, kpts)
    assert narrow == pytest.approx(np.array([[45.0, 20.0, 55.0, 80.0]]))    # about the box's own centre
    edge = BoxConvention(centre="keypoints").apply(np.array([[84.0, 20.0, 100.0, 80.0]]), person(97.0)[None])
    assert edge == pytest.approx(np.array([[89.0, 20.0, 105.0, 80.0]]))      # cut by the image edge: not clipped


def test_a_person_without_confident_keypoints_keeps_the_box_centre():
    boxes = np.array([[10.0, 0.0, 30.0, 50.0], [10.0, 0.0, 30.0, 50.0]])
    kpts = np.stack([person(29.0, conf=0.3), person(29.0)])
    out = BoxConvention(centre="keypoints", width_scale=0.5).apply(boxes, kpts)
    assert out == pytest.approx(np.array([[15.0, 0.0, 25.0, 50.0], [24.0, 0.0, 34.0, 50.0]]))
    assert BoxConvention(centre="keypoints").apply(boxes, None) == pytest.approx(boxes)   # det.txt: no keypoints


@pytest.mark.parametrize("name", ["sort", "bytetrack", "depth_sort", "appearance"])
def test_every_tracker_tracks_and_reports_in_the_configured_convention(name):
    s = dataclasses.replace(TrackingSettings(tracker=name), box_centre="keypoints", box_width_scale=0.5)
    plain, shifted = make_tracker(TrackingSettings(tracker=name)), make_tracker(s)
    boxes = np.array([[100.0, 100.0, 160.0, 300.0]], np.float32)
    kpts = person(140.0)[None]
    emb = np.ones((1, 8), np.float32) / np.sqrt(8)
    for k in range(6):     # a person standing still: every tracker confirms and reports it
        det = Detections(boxes, np.array([0.9], np.float32), kpts, None, emb, k)
        frame = Frame(index=k, t=0.2 * k, bgr=np.zeros((480, 640, 3), np.uint8))
        a, b = plain.update(det, frame), shifted.update(det, frame)
    assert len(a) == len(b) == 1
    assert a[0].box == pytest.approx([100.0, 100.0, 160.0, 300.0], abs=0.5)
    assert b[0].box == pytest.approx([125.0, 100.0, 155.0, 300.0], abs=0.5)
    assert det.boxes[0] == pytest.approx([100.0, 100.0, 160.0, 300.0])   # the detections are not changed
