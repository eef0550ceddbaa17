"""Evidence a re-identification needs besides the one-class score ("when unsure, not
re-identified").

- Plausibility: a candidate must stand where the target can be after being lost ``dt``
  seconds: within ``gate_margin_m + max_speed_mps * dt`` of its last seen position,
  in metres between camera-frame positions where both are known, else between the
  boxes' foot points in pixels, scaled by the boxes' height (``person_height_m``).
- Calibration against everyone seen besides the target: the candidate's descriptor must
  be nearer the target's gallery than any other person's gallery by ``calib_margin``
  (cosine), after removing the mean descriptor of everyone seen (``centred``): the CNN's
  ReLU features are all positive, so raw cosines of different people sit near 1.
- The one who hid the target (``occluder_ratio``, :meth:`Evidence.occluder`; judged by the
  state machine on a track's birth box, edge_app.reid.target_link): a track born within
  ``occluder_s`` of the loss with a box much larger than the target's stands much nearer the
  camera; at 1 m such a person (someone who stepped in between) is inside any gate.
No threads; arrays only.
"""
from __future__ import annotations

import collections
from dataclasses import dataclass
from typing import Optional

import numpy as np

from edge_app.tracking.birth_hint import feet_within


class Ring:
    """The last ``size`` rows added (a fixed array)."""

    def __init__(self, size: int):
        self.size = size
        self.data: Optional[np.ndarray] = None
        self.n = 0
        self.next = 0

    def add(self, v: np.ndarray) -> None:
        if self.data is None:
            self.data = np.zeros((self.size, len(v)), np.float32)
        self.data[self.next] = v
        self.next = (self.next + 1) % self.size
        self.n = min(self.n + 1, self.size)

    def rows(self) -> np.ndarray:
        return np.zeros((0, 0), np.float32) if self.data is None else self.data[:self.n]


OCCLUDER_SIGHTINGS = 10   # the target's size for the occluder check: its largest box of its last 10 sightings (2 s at 5 Hz)


def _descriptor(track, descriptors) -> Optional[np.ndarray]:
    if descriptors is None or track.det_index is None or track.det_index >= len(descriptors):
        return None
    d = np.asarray(descriptors[track.det_index], np.float32)
    return d if np.all(np.isfinite(d)) and np.any(d) else None


def _finite_xyz(track) -> Optional[np.ndarray]:
    if track.xyz is None:
        return None
    x = np.asarray(track.xyz, np.float64)
    return x if x.shape == (3,) and np.all(np.isfinite(x)) else None


def _ground(track, person_height_m: float) -> tuple:
    """``(camera-frame position or None, foot point in pixels, pixels per metre)``."""
    b = np.asarray(track.box, np.float64)
    return _finite_xyz(track), np.array([(b[0] + b[2]) / 2.0, b[3]]), float(b[3] - b[1]) / person_height_m


def _gate_distance(history, cand, t: float, person_height_m: float) -> float:
    """Metres from ``cand`` to the constant-velocity prediction at ``t``: camera-frame
    positions where the whole history and the candidate have them, else foot points."""
    q_xyz, q_px, q_scale = _ground(cand, person_height_m)
    metric = q_xyz is not None and all(h[1] is not None for h in history)
    k, scale = (1, 1.0) if metric else (2, (history[-1][3] + q_scale) / 2.0)
    (t0, p0), (t1, p1) = (history[0][0], history[0][k]), (history[-1][0], history[-1][k])
    v = (p1 - p0) / (t1 - t0) if t1 - t0 > 1e-6 else 0.0 * p1
    q = q_xyz if metric else q_px
    return float(np.linalg.norm(q - (p1 + v * max(t - t1, 0.0)))) / scale


@dataclass
class TrackBox:
    """A box (and its camera-frame position, if known) where the evidence checks expect a track."""

    box: np.ndarray
    xyz: Optional[np.ndarray] = None


def reach_m(s, gap: float) -> float:
    """How far (m) a person can have walked in ``gap`` seconds (``s``: the target settings):
    ``gate_margin_m + max_speed_mps x gap``."""
    return s.gate_margin_m + s.max_speed_mps * max(gap, 0.0)


def at_side(box, image_shape, margin: float) -> bool:
    """Whether ``box`` lies within ``margin`` (a fraction of the image width) of its left or right side."""
    if image_shape is None:
        return False
    w = image_shape[1]
    return bool(box[0] <= margin * w or box[2] >= (1 - margin) * w)


def at_border(box, image_shape, margin: float, tall_fraction: float = 1.0) -> bool:
    """Whether ``box`` lies within ``margin`` (a fraction of the image size) of a border where
    a person can walk out of (or into) the image. The sides always count; the top and bottom
    only for a box no taller than ``tall_fraction`` of the image: a taller box cut by them is a
    close person the frame cuts (a camera at person height frames a person at 1 m from head to
    shins), not one walking out."""
    if image_shape is None:
        return False
    if at_side(box, image_shape, margin):
        return True
    h = image_shape[0]
    if box[3] - box[1] > tall_fraction * h:
        return False
    return bool(box[1] <= margin * h or box[3] >= (1 - margin) * h)


def _cut(box, image_shape, margin: float) -> bool:
    """Whether ``box`` is cut by the image's top or bottom (within ``margin`` of its height)."""
    if image_shape is None:
        return False
    h = image_shape[0]
    return bool(box[1] <= margin * h or box[3] >= (1 - margin) * h)


class Evidence:
    """What the state machine learns about the target while it is visible (see module doc)."""

    def __init__(self, ts):
        self.s = ts
        self.last_box: Optional[np.ndarray] = None
        self.last_xyz: Optional[np.ndarray] = None
        self.last_t: Optional[float] = None
        self.pos = Ring(ts.gallery_size)
        self.neg = Ring(ts.gallery_size)
        self._sum: Optional[np.ndarray] = None
        self._count = 0
        self.history = collections.deque(maxlen=64)   # (t, xyz or None, foot px, px per m)
        self.boxes = collections.deque(maxlen=OCCLUDER_SIGHTINGS)   # the target's last boxes (occluder)

    def observe(self, target, others: list, descriptors, t: Optional[float]) -> None:
        self.last_box = np.asarray(target.box, np.float64)
        self.boxes.append(self.last_box)
        self.last_xyz = _finite_xyz(target)
        self.last_t = t
        if t is not None:
            self.history.append((t,) + _ground(target, self.s.person_height_m))
            # the last velocity_window_s seen, but at least two sightings (a velocity) when there are
            while len(self.history) > 2 and t - self.history[0][0] > self.s.velocity_window_s + 1e-9:
                self.history.popleft()
        for tr, ring in [(target, self.pos)] + [(o, self.neg) for o in others]:
            d = _descriptor(tr, descriptors)
            if d is None:
                continue
            ring.add(d)
            self._sum = d.astype(np.float64) if self._sum is None else self._sum + d
            self._count += 1

    def _centre(self, x: np.ndarray) -> np.ndarray:
        if self.s.centred and self._count:
            x = x - (self._sum / self._count).astype(np.float32)
        n = np.linalg.norm(x, axis=-1, keepdims=True)
        return x / np.maximum(n, 1e-12)

    def plausible(self, cand, t: Optional[float]) -> bool:
        if t is None or self.last_t is None or self.last_box is None:
            return True
        reach = reach_m(self.s, t - self.last_t)
        xyz = _finite_xyz(cand)
        if xyz is not None and self.last_xyz is not None:
            return bool(float(np.linalg.norm(xyz - self.last_xyz)) <= reach)
        last = self.last_box
        return bool(feet_within(cand.box, ((last[0] + last[2]) / 2.0, last[3]), last[3] - last[1], reach,
                                self.s.person_height_m)[0])

    def gate_radius(self, t: Optional[float]) -> float:
        """The predicted gate's radius (m) at ``t``: ``gate_margin_m + handover_speed_error_mps
        * time lost``, at most ``handover_max_gate_m``."""
        if t is None or not self.history:
            return 0.0
        grown = self.s.gate_margin_m + self.s.handover_speed_error_mps * max(t - self.history[-1][0], 0.0)
        return min(grown, self.s.handover_max_gate_m)

    def gate_distance(self, cand, t: Optional[float]) -> Optional[float]:
        """Metres from ``cand`` to the target's constant-velocity prediction at ``t``; None
        without a last sighting. A detection without depth is measured on foot points."""
        if t is None or not self.history:
            return None
        return _gate_distance(self.history, cand, t, self.s.person_height_m)

    def heading_error(self, cand, frame_dt: Optional[float]) -> Optional[float]:
        """m/s between ``cand``'s own velocity (the tracker's box-centre velocity, px per
        frame of ``frame_dt`` s, scaled by its box height) and the target's last velocity
        (foot points over its last ``velocity_window_s`` seen); None where either is unknown."""
        v = getattr(cand, "velocity_px", None)
        if v is None or not frame_dt or not self.history:
            return None
        (t0, _, p0, s0), (t1, _, p1, s1) = self.history[0], self.history[-1]
        # seen once: the gate predicts it standing, so the new track must be nearly still too
        v_t = (p1 - p0) / (t1 - t0) / ((s0 + s1) / 2.0) if t1 - t0 > 1e-6 else 0.0 * p1
        scale = float(cand.box[3] - cand.box[1]) / self.s.person_height_m
        v_c = np.asarray(v, np.float64)[:2] / frame_dt / max(scale, 1e-6)
        return float(np.linalg.norm(v_c - v_t))

    def left_view(self, image_shape, margin: float) -> bool:
        """Whether the target may have walked out of the image: its last box at a border
        (:func:`at_border`). (Its prediction leaving the image is no sign: a person who stopped
        or turned behind an occluder is predicted out.)"""
        return self.last_box is not None and at_border(self.last_box, image_shape, margin, self.s.exit_tall_fraction)

    def occluder(self, cand, image_shape=None) -> bool:
        """Whether ``cand``'s box is taller than ``occluder_ratio`` x the target's tallest box of its
        last sightings (wider than its widest cut one, where ``cand`` and those are cut by the
        image's top or bottom: then the height says nothing; ETH-Bahnhof: a target's last box is
        often the part of it still seen beside whoever hides it): someone
        that much nearer the camera than where the target was, such as the person who stepped in
        front of it and hid it (at 1 m, a person between camera and target stands inside any gate
        around the target), not the target coming out where it was hidden. A box's width varies
        with the pose (ETH-Bahnhof: 32-54 px for one walker within a second), its height little."""
        r = self.s.occluder_ratio
        if r <= 0 or not self.boxes:
            return False
        c = np.asarray(cand.box, np.float64)
        # the target's size over its last sightings: a target fading behind something shrinks first
        cut = [b for b in self.boxes if _cut(b, image_shape, self.s.exit_margin)]
        if _cut(c, image_shape, self.s.exit_margin) and cut:
            return bool(c[2] - c[0] > r * max(max(b[2] - b[0] for b in cut), 1e-6))
        return bool(c[3] - c[1] > r * max(max(b[3] - b[1] for b in self.boxes), 1e-6))

    def birth_in_gate(self, sighting: tuple) -> bool:
        """Whether a track first seen at ``sighting`` ``(t, xyz or None, foot px, px per m)`` was
        born inside the target's gate at that time (:meth:`gate_radius`) around where it was last
        seen or where its constant-velocity walk leads: a person who stopped or turned behind an
        occluder comes out where they went in, one who walked on where the walk leads."""
        if not self.history:
            return False
        metric = sighting[1] is not None and all(h[1] is not None for h in self.history)
        k, scale = (1, 1.0) if metric else (2, (self.history[-1][3] + sighting[3]) / 2.0)
        (t0, p0), (t1, p1) = (self.history[0][0], self.history[0][k]), (self.history[-1][0], self.history[-1][k])
        v = (p1 - p0) / (t1 - t0) if t1 - t0 > 1e-6 else 0.0 * p1
        q = np.asarray(sighting[k], np.float64)
        d = min(np.linalg.norm(q - p1), np.linalg.norm(q - (p1 + v * max(sighting[0] - t1, 0.0)))) / max(scale, 1e-6)
        return bool(d <= self.gate_radius(sighting[0]))

    def predicted_gate(self, cand, t: Optional[float]) -> bool:
        """Whether ``cand`` stands inside the target's predicted gate at time ``t``
        (module doc); False without a last sighting."""
        d = self.gate_distance(cand, t)
        return d is not None and d <= self.gate_radius(t)

    def appearance_margin(self, cand, descriptors) -> Optional[float]:
        """max centred cosine to the target's gallery minus that to everyone else's; None
        without a descriptor or a gallery; 2 (the largest) when nobody else was seen."""
        d = _descriptor(cand, descriptors)
        if d is None or not self.pos.n:
            return None
        c = self._centre(d)
        s_pos = float(np.max(self._centre(self.pos.rows()) @ c))
        if not self.neg.n:
            return 2.0   # nobody else seen: the largest cosine margin
        return s_pos - float(np.max(self._centre(self.neg.rows()) @ c))

    def reject(self, cand, descriptors, t: Optional[float], margin=None) -> Optional[str]:
        """Why ``cand`` may not be re-identified now (None: no objection). ``margin``: its
        :meth:`appearance_margin` when the caller has it. With ``track_calibration`` the
        margin is judged over the candidate's track (edge_app.reid.decision), not here."""
        if self.s.plausibility and not self.plausible(cand, t):
            return "implausible"
        if self.s.calibration:
            m = self.appearance_margin(cand, descriptors) if margin is None else margin
            if m is None:
                return "no_descriptor"
            if m < self.s.calib_margin and not self.s.track_calibration:
                return "appearance"
        return None
