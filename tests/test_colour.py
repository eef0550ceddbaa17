"""Colour statistics per body band (edge_app.inference.colour) on real person crops."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from edge_app.inference.colour import BANDS, colour_descriptor, colour_descriptors

ROOT = Path(__file__).resolve().parents[1]
CCF = ROOT.parent / "shared" / "data" / "reid" / "ccf"


def _cos(a, b):
    return float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12))


def _crop(name):
    img = cv2.imread(str(CCF / name), cv2.IMREAD_COLOR)
    assert img is not None, f"{CCF / name} missing"
    return img


def test_shapes_are_bands_by_bins_and_an_unknown_space_is_named():
    img = _crop("p01.jpg")
    assert colour_descriptor(img, "hsv").shape == (len(BANDS), 36)
    assert colour_descriptor(img, "lab").shape == (len(BANDS), 68)
    assert colour_descriptor(img, "chroma").shape == (len(BANDS), 68)
    with pytest.raises(ValueError, match="'rgb'"):
        colour_descriptor(img, "rgb")


def test_chromaticity_ignores_a_global_change_of_brightness_hsv_grey_bins_do_not():
    img = _crop("p01.jpg")
    dark = np.clip(img.astype(np.float64) * 0.6, 0, 255).astype(np.uint8)
    a, b = colour_descriptor(img, "chroma"), colour_descriptor(dark, "chroma")
    assert min(_cos(x, y) for x, y in zip(a, b)) > 0.99
    # each band's histogram is a distribution: its square root has unit norm
    assert np.allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-5)


def test_same_person_later_is_nearer_than_the_distractors_of_that_moment():
    """ccf moment 12: the target's crop is nearer its moment-1..10 crops than both
    distractors seen at moment 12 are (cosine of the torso+legs bands, lab)."""
    gallery = [colour_descriptor(_crop(f"p{k:02d}.jpg"), "lab")[1:].ravel() for k in range(1, 11)]
    def best(name):
        q = colour_descriptor(_crop(name), "lab")[1:].ravel()
        return max(_cos(q, g) for g in gallery)
    assert best("p12.jpg") > max(best("n12-01.jpg"), best("n12-02.jpg"))


def test_frame_boxes_are_clipped_and_a_box_outside_the_image_is_unknown():
    img = _crop("p01.jpg")
    h, w = img.shape[:2]
    frame = np.zeros((h + 20, w + 40, 3), np.uint8)
    frame[10:10 + h, 20:20 + w] = img
    boxes = np.array([[20, 10, 20 + w, 10 + h], [-50, -50, -10, -10], [20, 10, 20 + w + 500, 10 + h]], float)
    d = colour_descriptors(frame, boxes, "hsv")
    assert d.shape == (3, len(BANDS), 36)
    assert np.allclose(d[0], colour_descriptor(img, "hsv"))
    assert np.all(np.isnan(d[1]))
    assert np.all(np.isfinite(d[2]))   # clipped to the image, like the embedder's crop
