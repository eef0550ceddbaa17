"""Where the detector's band second pass goes when ``detector.band.placement`` is ``auto``:
placed from the full-frame pass's own people, not from any ground truth.

On a flat ground seen by a camera that does not roll, a person's image height is linear in
the row of their feet, and zero at the horizon: ``h = slope * (foot_row - horizon)``
(Hoiem, Efros and Hebert, "Putting Objects in Perspective", CVPR 2006, eq. 1 with the
camera-height prior dropped). The full pass finds the near, large people well; a robust line
fit (Siegel's repeated medians) through their (foot row, height) pairs gives where smaller people must stand:

- the band ends (bottom) at the foot row where the fit gives the full pass's *floor*: the
  ``auto_floor_quantile`` of the heights it finds. Below that row the full pass finds people;
  above it they shrink under what it finds.
- it begins (top) at the head of the farthest person worth finding: one ``auto_min_px`` tall
  in the band's input pixels (at the band graph's nominal scale, its width over the frame's),
  but no higher than the rows the fixed-size graph holds at that scale above the bottom (a
  taller band would be shrunk into the graph and lose the pixels it is for; the rows nearest
  the floor, the nearest of the people too small for the full pass, are kept).
- there is no band when the floor is not small for the network (``auto_small_px`` full-pass
  input pixels: everyone it sees is large, as at a robot's head height), when fewer than
  ``auto_min_people`` confident people were seen, or when the fit shows no perspective (a
  slope <= 0: a top-down or tilted view the model does not describe).

:class:`AutoBand` keeps the latest people, places the band after ``auto_warmup_frames`` and
again every ``auto_update_every`` frames, moving it only when an edge moves by more than
``auto_hysteresis`` of the frame height. No threads, no clock: a frame counter.
"""
from __future__ import annotations

import collections
import logging
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from edge_app.inference.settings import BandSettings

log = logging.getLogger(__name__)
MAX_FIT = 400   # people in one fit (~5 ms); more are subsampled


@dataclass(frozen=True)
class GroundFit:
    """``height = slope * (foot_row - horizon)`` in frame pixels, from ``n`` people."""

    slope: float
    horizon: float
    n: int

    def foot_row_for(self, height_px: float) -> float:
        return self.horizon + height_px / self.slope


def fit_ground(foot_rows: np.ndarray, heights: np.ndarray) -> Optional[GroundFit]:
    """Siegel repeated-medians line of height against foot row (robust to a stray box); None without a
    perspective (all feet on one row, or heights that do not grow towards the camera)."""
    from scipy.stats import siegelslopes

    y, h = np.asarray(foot_rows, np.float64), np.asarray(heights, np.float64)
    if len(y) > MAX_FIT:   # repeated medians cost O(n^2): an even subsample, deterministic
        pick = np.linspace(0, len(y) - 1, MAX_FIT).round().astype(int)
        y, h = y[pick], h[pick]
    if len(y) < 3 or np.ptp(y) <= 0:
        return None
    slope, intercept = siegelslopes(h, y)
    if not np.isfinite(slope) or slope <= 0:
        return None
    return GroundFit(float(slope), float(-intercept / slope), len(y))


def place_band(foot_rows: np.ndarray, heights: np.ndarray, frame_w: int, frame_h: int,
               full_scale: float, band: BandSettings,
               was_on: bool = False) -> tuple[Optional[tuple[float, float]], str]:
    """``((top, bottom) as fractions of the frame height, why)``, or ``(None, why)`` for no band.

    ``foot_rows``/``heights``: the full pass's confident people (frame pixels);
    ``full_scale``: full-pass input pixels per frame pixel (the letterbox scale). The small-people
    gate has hysteresis: a band that is on (``was_on``) goes off only above
    ``auto_small_px * (1 + auto_hysteresis)``, one that is off comes on only below ``(1 - ...)``."""
    n = len(heights)
    if n < band.auto_min_people:
        return None, f"{n} confident people seen, {band.auto_min_people} needed"
    floor_px = float(np.quantile(np.asarray(heights, np.float64), band.auto_floor_quantile))
    gate = band.auto_small_px * (1.0 + band.auto_hysteresis if was_on else 1.0 - band.auto_hysteresis)
    if floor_px * full_scale >= gate:
        return None, (f"the full pass finds everyone large (floor {floor_px * full_scale:.0f} input px "
                      f">= {gate:.0f})")
    fit = fit_ground(foot_rows, heights)
    if fit is None:
        return None, "no ground-plane perspective in the people seen (height does not grow with the foot row)"
    bottom = min(float(frame_h), fit.foot_row_for(floor_px) + band.edge_px)
    # band-input px per frame px, width-bound inside the graph's margin
    nominal = (band.width - 2 * band.margin_px) / float(frame_w)
    min_px = band.auto_min_px / nominal
    far_top = max(0.0, fit.foot_row_for(min_px) - min_px - band.edge_px)
    # the graph holds height / nominal frame rows at its nominal scale: a taller band would be
    # letterboxed smaller and lose the pixels it is for, so it keeps the rows nearest the floor
    # (the people just too small for the full pass, the nearest of the small ones)
    # (two rows short of it: the letterbox then keeps the exact width-bound scale; an exact fill
    # rounds the width to one pixel short, and the band's scores dropped by ~0.15 with it)
    rows = float(np.floor((band.height - 2 * band.margin_px) / nominal) - 2)
    top = max(far_top, bottom - rows)
    if bottom - top < min_px:
        return None, f"the rows where people are small ({top:.0f}-{bottom:.0f}) lie outside the frame"
    why = (f"{n} people, height = {fit.slope:.3f} x (foot row - {fit.horizon:.0f}); floor {floor_px:.0f} px "
           f"at row {bottom:.0f}, a {min_px:.0f} px person's head at row {far_top:.0f}"
           + ("" if top == far_top else f", {rows:.0f} rows at the graph's {nominal:.2f}x: "
              f"from row {top:.0f}"))
    return (top / frame_h, bottom / frame_h), why


class AutoBand:
    """The band placement of one camera, from the full pass's detections frame by frame."""

    def __init__(self, band: BandSettings):
        self.settings = band
        self._feet: collections.deque = collections.deque(maxlen=band.auto_samples)
        self._heights: collections.deque = collections.deque(maxlen=band.auto_samples)
        self.frames = 0
        self.current: Optional[tuple[float, float]] = None
        self.why = "warming up"
        self.placements = 0     # how often the band was placed or moved (or switched off)
        self._decided = False   # placed (or switched off) once from enough people

    def observe(self, boxes: np.ndarray, scores: np.ndarray, frame_w: int, frame_h: int,
                full_scale: float) -> None:
        """One frame of the full pass: its confident people enter the fit."""
        s = self.settings
        b = np.asarray(boxes, np.float64).reshape(-1, 4)
        ok = np.asarray(scores) >= s.auto_min_score
        # a box cut by the frame's bottom edge has no foot row; one cut at the top is too short
        ok &= (b[:, 3] < frame_h - s.edge_px) & (b[:, 1] > s.edge_px)
        self._feet.extend(b[ok, 3].tolist())
        self._heights.extend((b[ok, 3] - b[ok, 1]).tolist())
        self.frames += 1
        due = self.frames - s.auto_warmup_frames
        # until the scene has shown enough people, every frame after the warm-up may place the
        # band (not only every auto_update_every-th: the far people wait for it)
        if due >= 0 and (not self._decided or due % s.auto_update_every == 0):
            self._update(frame_w, frame_h, full_scale)

    def _update(self, frame_w: int, frame_h: int, full_scale: float) -> None:
        new, why = place_band(np.asarray(self._feet), np.asarray(self._heights), frame_w, frame_h,
                              full_scale, self.settings, was_on=self.current is not None)
        self._decided = self._decided or len(self._heights) >= self.settings.auto_min_people
        old = self.current
        moved = (new is None) != (old is None) or (
            new is not None and max(abs(new[0] - old[0]), abs(new[1] - old[1])) > self.settings.auto_hysteresis)
        if new is None and old is None:
            self.why = why      # still off: say the latest reason
        if moved or self.placements == 0:
            self.placements += 1
            self.current, self.why = new, why
            log.info("detector band (auto): %s (%s)",
                     "off" if new is None else f"rows {100 * new[0]:.0f}-{100 * new[1]:.0f} %", why)

    def band(self) -> Optional[BandSettings]:
        """The band to run now (the settings with this placement), or None."""
        if self.current is None:
            return None
        return replace(self.settings, top=self.current[0], bottom=self.current[1])
