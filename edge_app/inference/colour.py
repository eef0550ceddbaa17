"""Colour statistics of a person per body band (head, torso, legs), for same-day identity.

Each band is a horizontal slice of the person's box (fractions of its height), narrowed to
its central ``width`` share to leave out most of the background. Per band a histogram of
the pixels in one colour space, square-rooted (Hellinger: cosines of the result compare
distributions):

- ``hsv``: hue x saturation (8 x 4) for coloured pixels, and 4 value bins for grey ones;
- ``lab``: CIE a* x b* chroma (8 x 8 over the range clothes take), and 4 lightness bins
  relative to the band's own median (8-bit sRGB Lab: a* and b* still move somewhat with
  brightness);
- ``chroma``: r, g chromaticity (R, G over R + G + B: intensity removed, 8 x 8) and 4
  intensity bins relative to the median: a global scaling of the intensity moves neither.

For the whole frame: :func:`colour_descriptors` (boxes clipped to the image, as the
embedder crops them).

Empty bands (a crop too small) give a zero row. No threads; arrays only.
"""
from __future__ import annotations

import cv2
import numpy as np

BANDS = ((0.0, 0.2), (0.2, 0.55), (0.5, 0.95))   # head, torso, legs (rough adult proportions)
SPACES = ("hsv", "lab", "chroma")


def _rel_intensity(v: np.ndarray) -> np.ndarray:
    """4-bin histogram of intensity over the band's median (0.5x .. 2x, log-spaced)."""
    med = max(float(np.median(v)), 1.0)
    r = np.log2(np.maximum(v, 1.0) / med)
    return np.histogram(np.clip(r, -1.0, 0.999), bins=4, range=(-1.0, 1.0))[0].astype(np.float64)


def _band_hist(px: np.ndarray, space: str) -> np.ndarray:
    """Histogram of ``px`` [n, 3] BGR uint8 pixels."""
    if space == "hsv":
        hsv = cv2.cvtColor(px[None], cv2.COLOR_BGR2HSV)[0].astype(np.float64)
        coloured = (hsv[:, 1] >= 40) & (hsv[:, 2] >= 40)
        hs = np.histogram2d(hsv[coloured, 0], hsv[coloured, 1], bins=(8, 4), range=((0, 180), (40, 256)))[0]
        grey = np.histogram(hsv[~coloured, 2], bins=4, range=(0, 256))[0]
        return np.concatenate([hs.ravel(), grey])
    if space == "lab":
        lab = cv2.cvtColor(px[None], cv2.COLOR_BGR2LAB)[0].astype(np.float64)
        ab = np.histogram2d(np.clip(lab[:, 1], 96, 159.9), np.clip(lab[:, 2], 96, 159.9), bins=8,
                            range=((96, 160), (96, 160)))[0]
        return np.concatenate([ab.ravel(), _rel_intensity(lab[:, 0])])
    f = px.astype(np.float64)
    s = np.maximum(f.sum(axis=1), 1.0)
    r, g = f[:, 2] / s, f[:, 1] / s
    rg = np.histogram2d(np.clip(r, 0.1, 0.599), np.clip(g, 0.1, 0.599), bins=8, range=((0.1, 0.6), (0.1, 0.6)))[0]
    return np.concatenate([rg.ravel(), _rel_intensity(s / 3.0)])


def colour_descriptor(crop: np.ndarray, space: str = "lab", bands=BANDS, width: float = 0.6) -> np.ndarray:
    """``[len(bands), D]`` float32 square-rooted, normalised histograms of a BGR person crop."""
    if space not in SPACES:
        raise ValueError(f"colour space {space!r}: expected one of {SPACES}")
    h, w = crop.shape[:2]
    x0, x1 = int(round(w * (1 - width) / 2)), int(round(w * (1 + width) / 2))
    rows = []
    for top, bottom in bands:
        y0, y1 = int(round(top * h)), int(round(bottom * h))
        band = crop[y0:y1, x0:x1].reshape(-1, 3)
        if len(band) == 0:
            rows.append(None)
            continue
        hist = _band_hist(np.ascontiguousarray(band), space)
        rows.append(np.sqrt(hist / max(hist.sum(), 1.0)))
    d = next((len(r) for r in rows if r is not None), len(_band_hist(np.zeros((1, 3), np.uint8), space)))
    return np.stack([np.zeros(d) if r is None else r for r in rows]).astype(np.float32)


def colour_descriptors(bgr: np.ndarray, boxes, space: str = "lab") -> np.ndarray:
    """``[N, 3, D]`` descriptors of the ``boxes`` (x1, y1, x2, y2) in a BGR frame; NaN rows for a
    box with no pixels in the image (unknown, as the embedder's)."""
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    h, w = bgr.shape[:2]
    d = colour_descriptor(np.zeros((1, 1, 3), np.uint8), space).shape[1]
    out = np.full((len(b), len(BANDS), d), np.nan, np.float32)
    for i, (x1, y1, x2, y2) in enumerate(b):
        if not np.all(np.isfinite((x1, y1, x2, y2))):
            continue
        xa, ya = int(np.clip(np.floor(x1), 0, w)), int(np.clip(np.floor(y1), 0, h))
        xb, yb = int(np.clip(np.ceil(x2), 0, w)), int(np.clip(np.ceil(y2), 0, h))
        if xb - xa >= 1 and yb - ya >= 1:
            out[i] = colour_descriptor(bgr[ya:yb, xa:xb], space)
    return out
