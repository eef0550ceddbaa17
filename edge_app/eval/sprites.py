"""Sprite bank: real person crops with a foreground mask, for compositing benchmark scenes.

Sources (all real pixels):
- ``vtest.avi`` (OpenCV's pedestrian video): people detected at high resolution, tracked so
  one person's crops share an identity, kept only when clean (score, not cut by the border,
  no other box nearby, keypoints seen and in head-above-hips-above-ankles order);
- ``bus.jpg`` / ``zidane.jpg`` (ultralytics assets): the clean people among their detections;
- ``reid/ccf``: the target (``pNN.jpg``) and its look-alike distractors (``nNN-XX.jpg``).
Each crop is cut with OpenCV GrabCut, seeded by the box (outside = background) and the
keypoint skeleton (sure foreground); the sprite is the crop tight around its mask. A
whole-person crop (the ccf crops: the image is the person's box, head at the top, feet at the
bottom) is seeded with a sure-foreground column over its full height and keeps its full
height: GrabCut alone lost the legs where trousers match the ground (p13: 96 of 128 rows), and
the sprite, cut to that mask and scaled to ``person_height_m``, was a stretched, legless person.

On disk (``<cache_dir>/<bank_dir>``): ``index.json`` plus one BGRA PNG per sprite (alpha =
mask), written by ``edge_app.cli_scenes`` (``load_or_build_bank`` builds it on first use; the
bank is cached, never committed); this module only reads it.
"""
from __future__ import annotations

import dataclasses
import glob
import json
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from edge_app.eval.scenes_settings import ScenesSettings
from edge_app.types import SKELETON

log = logging.getLogger(__name__)

# 2: whole-person crops keep their full height (a bank of version 1 is rebuilt).
BANK_VERSION = 2
TARGET, LOOK_ALIKE, CROWD = "target", "look_alike", "crowd"
# COCO keypoint indices used by the plausibility check.
NOSE, L_SHOULDER, R_SHOULDER, L_HIP, R_HIP, L_ANKLE, R_ANKLE = 0, 5, 6, 11, 12, 15, 16


@dataclass
class Sprite:
    """One person crop: ``bgr`` [h, w, 3] and ``mask`` [h, w] uint8 (255 = person)."""

    bgr: np.ndarray
    mask: np.ndarray
    source: str

    @property
    def fill(self) -> float:
        return float(np.count_nonzero(self.mask)) / max(self.mask.size, 1)


@dataclass
class SpriteBank:
    """Sprite identities (one clothing style each) and their crops, in a fixed order."""

    identities: dict = field(default_factory=dict)   # name -> list[Sprite]
    kinds: dict = field(default_factory=dict)        # name -> target | look_alike | crowd
    sources: list = field(default_factory=list)      # which sources went in

    def of_kind(self, kind: str) -> list[str]:
        return sorted(n for n, k in self.kinds.items() if k == kind)

    def add(self, name: str, kind: str, sprites: list) -> None:
        if sprites:
            self.identities[name] = list(sprites)
            self.kinds[name] = kind

    @classmethod
    def load(cls, folder: str | Path) -> "SpriteBank":
        folder = Path(folder)
        path = folder / "index.json"
        try:
            index = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise FileNotFoundError(f"{path}: no readable sprite bank index ({e})") from None
        bank = cls(sources=list(index.get("sources", [])))
        for ident in index["identities"]:
            sprites = []
            for item in ident["sprites"]:
                img = cv2.imread(str(folder / item["file"]), cv2.IMREAD_UNCHANGED)
                if img is None or img.ndim != 3 or img.shape[2] != 4:
                    raise ValueError(f"{folder / item['file']}: not a BGRA sprite PNG")
                sprites.append(Sprite(img[:, :, :3].copy(), img[:, :, 3].copy(), item["source"]))
            bank.add(ident["name"], ident["kind"], sprites)
        return bank


# --------------------------------------------------------------------------- cutting

def _seed_mask(shape, box_in_roi, keypoints_in_roi, s: ScenesSettings, touch_edges: bool) -> np.ndarray:
    """GrabCut's initial labels: background outside the box, probable foreground inside, the
    keypoint skeleton (or, without keypoints, the box's central column) sure foreground."""
    h, w = shape
    m = np.full((h, w), cv2.GC_BGD, np.uint8)
    x1, y1, x2, y2 = [int(round(v)) for v in box_in_roi]
    x1, y1, x2, y2 = max(x1, 0), max(y1, 0), min(x2, w), min(y2, h)
    m[y1:y2, x1:x2] = cv2.GC_PR_BGD
    bw, bh = max(x2 - x1, 1), max(y2 - y1, 1)
    # An upright ellipse in the box is probably the person.
    cv2.ellipse(m, (((x1 + x2) / 2.0, (y1 + y2) / 2.0), (bw * 0.8, bh * 0.98), 0.0), int(cv2.GC_PR_FGD), -1)
    if touch_edges:
        # A crop that is the box itself: only its left/right columns are surely background.
        m[:, :1] = cv2.GC_BGD
        m[:, -1:] = cv2.GC_BGD
    thick = max(2, int(round(bw / 8)))
    seen = []
    if keypoints_in_roi is not None:
        kp = keypoints_in_roi
        seen = [i for i in range(kp.shape[0]) if kp[i, 2] >= s.bank_keypoint_conf]
        for a, b in SKELETON:
            if a in seen and b in seen:
                cv2.line(m, tuple(int(round(v)) for v in kp[a, :2]), tuple(int(round(v)) for v in kp[b, :2]),
                         int(cv2.GC_FGD), thick)
    if touch_edges:
        # The crop is the person's box: its central column runs from the head (top row) to the
        # feet (bottom row), so that column is surely the person over the whole height.
        cx = (x1 + x2) // 2
        cv2.line(m, (cx, y1), (cx, y2 - 1), int(cv2.GC_FGD), thick)
    elif len(seen) < 2:
        cx = (x1 + x2) // 2
        cv2.line(m, (cx, y1 + bh // 5), (cx, y1 + (bh * 3) // 4), int(cv2.GC_FGD), thick)
    return m


def cut_sprite(bgr: np.ndarray, box, keypoints: Optional[np.ndarray], s: ScenesSettings,
               source: str) -> Optional[Sprite]:
    """GrabCut the person in ``box`` out of ``bgr``; None when the cut fails (too little fill)."""
    H, W = bgr.shape[:2]
    x1, y1, x2, y2 = [float(v) for v in box]
    bw, bh = x2 - x1, y2 - y1
    pad_x, pad_y = s.grabcut_pad * bw, s.grabcut_pad * bh
    rx1, ry1 = int(max(0, np.floor(x1 - pad_x))), int(max(0, np.floor(y1 - pad_y)))
    rx2, ry2 = int(min(W, np.ceil(x2 + pad_x))), int(min(H, np.ceil(y2 + pad_y)))
    roi = np.ascontiguousarray(bgr[ry1:ry2, rx1:rx2])
    if roi.shape[0] < 8 or roi.shape[1] < 4:
        return None
    kp = None
    if keypoints is not None:
        kp = np.asarray(keypoints, np.float64).copy()
        kp[:, 0] -= rx1
        kp[:, 1] -= ry1
    touch = rx1 == 0 and rx2 == W and ry1 == 0 and ry2 == H
    mask = _seed_mask(roi.shape[:2], (x1 - rx1, y1 - ry1, x2 - rx1, y2 - ry1), kp, s, touch)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)  # GrabCut's GMM initialisation draws from OpenCV's RNG: keep it repeatable
    try:
        cv2.grabCut(roi, mask, None, bgd, fgd, s.grabcut_iterations, cv2.GC_INIT_WITH_MASK)
    except cv2.error as e:
        log.debug("%s: grabCut failed (%s)", source, e)
        return None
    sure = mask == cv2.GC_FGD   # GrabCut never relabels sure foreground: this is the seed
    fg = np.where(sure | (mask == cv2.GC_PR_FGD), 255, 0).astype(np.uint8)
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
    if n < 2:
        return None
    keep = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))  # the person is the largest blob
    fg = np.where(labels == keep, 255, 0).astype(np.uint8)
    fill = stats[keep, cv2.CC_STAT_AREA] / max(bw * bh, 1.0)
    if fill < s.min_mask_fill:
        return None
    if touch:
        # A whole-person crop: the person spans it from top to bottom whatever GrabCut kept, so
        # the sprite keeps every row (no stretching to person_height_m) and the seed column stays
        # painted; only the width is cut to the mask.
        fg[sure] = 255
        cols = np.flatnonzero(fg.any(axis=0))
        bx, bw2, by, bh2 = int(cols[0]), int(cols[-1] - cols[0] + 1), 0, roi.shape[0]
    else:
        bx, by, bw2, bh2 = (int(v) for v in stats[keep, :4])
        if bh2 < 0.6 * min(bh, roi.shape[0]):
            return None
    return Sprite(roi[by:by + bh2, bx:bx + bw2].copy(), fg[by:by + bh2, bx:bx + bw2].copy(), source)


# --------------------------------------------------------------------------- clean detections

def _mean_y(kp, idx, conf):
    ys = [kp[i, 1] for i in idx if kp[i, 2] >= conf]
    return float(np.mean(ys)) if ys else None


def keypoints_plausible(kp: np.ndarray, s: ScenesSettings) -> bool:
    """Enough keypoints seen, and head above shoulders above hips above ankles."""
    conf = s.bank_keypoint_conf
    if int((kp[:, 2] >= conf).sum()) < s.bank_min_keypoints:
        return False
    order = [_mean_y(kp, [NOSE], conf), _mean_y(kp, [L_SHOULDER, R_SHOULDER], conf),
             _mean_y(kp, [L_HIP, R_HIP], conf), _mean_y(kp, [L_ANKLE, R_ANKLE], conf)]
    known = [y for y in order if y is not None]
    return len(known) >= 3 and all(a < b for a, b in zip(known, known[1:]))


def clean_rows(det, image_shape, s: ScenesSettings, min_height: float, max_overlap: float = 0.0) -> list[int]:
    """Rows of ``det`` that make clean sprites (see the module doc). Another box may cover at
    most ``max_overlap`` of a box grown by ``bank_clearance`` (0: none may touch it)."""
    H, W = image_shape[:2]
    boxes = det.boxes.astype(np.float64)
    keep = []
    for i, b in enumerate(boxes):
        bw, bh = b[2] - b[0], b[3] - b[1]
        if det.scores[i] < s.bank_min_score or bh < min_height:
            continue
        m = s.bank_border_px
        if b[0] < m or b[1] < m or b[2] > W - m or b[3] > H - m:
            continue
        gx, gy = s.bank_clearance * bw, s.bank_clearance * bh
        grown = np.array([b[0] - gx, b[1] - gy, b[2] + gx, b[3] + gy])
        others = np.delete(boxes, i, axis=0)
        if len(others):
            ix = np.clip(np.minimum(others[:, 2], grown[2]) - np.maximum(others[:, 0], grown[0]), 0, None)
            iy = np.clip(np.minimum(others[:, 3], grown[3]) - np.maximum(others[:, 1], grown[1]), 0, None)
            if float((ix * iy).max()) > max_overlap * bw * bh:
                continue
        if det.keypoints is None or not keypoints_plausible(det.keypoints[i], s):
            continue
        keep.append(i)
    return keep


# --------------------------------------------------------------------------- sources

def ccf_sprites(ccf_dir: str, s: ScenesSettings, bank: SpriteBank) -> None:
    """The target (pNN) and the look-alikes (nNN-01 -> 'ccf-neg-01', nNN-02 -> 'ccf-neg-02')."""
    files = sorted(glob.glob(os.path.join(ccf_dir, "*.jpg")))
    if not files:
        raise FileNotFoundError(f"{ccf_dir}: no ccf crops (pNN.jpg, nNN-XX.jpg); they are the data "
                                f"folder's reid/ccf (../shared/data/reid/ccf beside the repository): "
                                f"give --ccf DIR")
    target, negs = [], {}
    for f in files:
        name = os.path.basename(f)
        img = cv2.imread(f)
        if img is None:
            raise ValueError(f"{f}: not a readable image")
        h, w = img.shape[:2]
        sp = cut_sprite(img, (0.0, 0.0, float(w), float(h)), None, s, f"ccf/{name}")
        if sp is None:
            log.warning("%s: GrabCut found no person; crop skipped", f)
            continue
        if re.fullmatch(r"p\d+\.jpg", name):
            target.append(sp)
        elif m := re.fullmatch(r"n\d+-(\d+)\.jpg", name):
            negs.setdefault(m.group(1), []).append(sp)
    bank.add("ccf-target", TARGET, target)
    for suffix, sps in sorted(negs.items()):
        bank.add(f"ccf-neg-{suffix}", LOOK_ALIKE, sps)


def image_sprites(images: list, detector, s: ScenesSettings, bank: SpriteBank) -> None:
    """Each clean person of each (name, BGR) image becomes its own identity."""
    for name, bgr in images:
        det = detector.detect(bgr)
        for k, i in enumerate(clean_rows(det, bgr.shape, s, s.bank_min_height_px, s.bank_image_max_overlap)):
            sp = cut_sprite(bgr, det.boxes[i], det.keypoints[i], s, f"{name}#{i}")
            if sp is not None:
                bank.add(f"{Path(name).stem}-{k:02d}", CROWD, [sp])


def vtest_sprites(video: str, detector, tracker, s: ScenesSettings, bank: SpriteBank) -> None:
    """Clean crops of the people tracked through vtest.avi, ``bank_crops_per_person`` each."""
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise FileNotFoundError(f"{video}: cannot open video")
    candidates: dict = {}   # track id -> [(frame no, box, keypoints)]
    frame_no = -1
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            frame_no += 1
            if frame_no % s.bank_frame_step:
                continue
            det = detector.detect(bgr, frame_no)
            tracks = tracker.update(det)
            clean = set(clean_rows(det, bgr.shape, s, s.bank_min_height_px))
            for t in tracks:
                if t.det_index is not None and t.det_index in clean:
                    i = t.det_index
                    candidates.setdefault(t.id, []).append((frame_no, det.boxes[i].copy(), det.keypoints[i].copy()))
    finally:
        cap.release()
    wanted: dict = {}   # frame no -> [(track id, box, kpts)]
    people = sorted((tid for tid, c in candidates.items() if len(c) >= s.bank_min_track_crops),
                    key=lambda tid: (-len(candidates[tid]), tid))[: s.bank_max_people]
    for tid in people:
        c = candidates[tid]
        picks = np.unique(np.linspace(0, len(c) - 1, min(s.bank_crops_per_person, len(c))).round().astype(int))
        for p in picks:
            wanted.setdefault(c[p][0], []).append((tid, c[p][1], c[p][2]))
    crops: dict = {}
    cap = cv2.VideoCapture(str(video))
    try:
        frame_no = -1
        last = max(wanted) if wanted else -1
        while frame_no < last:
            ok, bgr = cap.read()
            if not ok:
                break
            frame_no += 1
            for tid, box, kp in wanted.get(frame_no, []):
                sp = cut_sprite(bgr, box, kp, s, f"vtest.avi#{frame_no}")
                if sp is not None:
                    crops.setdefault(tid, []).append(sp)
    finally:
        cap.release()
    for k, tid in enumerate(people):
        if len(crops.get(tid, [])) >= min(s.bank_min_track_crops, s.bank_crops_per_person):
            bank.add(f"vtest-{k:02d}", CROWD, crops[tid])


# --------------------------------------------------------------------------- building

def _detector(cfg, models_dir: str, imgsz: int):
    from edge_app.inference.pose import PoseDetector

    return PoseDetector(models_dir, dataclasses.replace(cfg.detector, imgsz=imgsz), cfg.inference)


@dataclass
class BankAssets:
    """What building a bank reads, fetched by the caller (``export.scene_assets``: the
    library neither downloads nor exports). ``images``: (name, BGR image) pairs cut with
    the ``models_dir`` detector; ``vtest``: the vtest.avi path and ``high_res_models``: a
    models folder with the detector at ``bank_imgsz`` (both None: no vtest walkers)."""

    ccf_dir: str
    models_dir: str
    images: list = field(default_factory=list)
    vtest: Optional[str] = None
    high_res_models: Optional[str] = None


def build_bank(cfg, s: ScenesSettings, assets: BankAssets) -> SpriteBank:
    """Cut every source's people (see the module doc) into a new bank."""
    bank = SpriteBank()
    ccf_sprites(assets.ccf_dir, s, bank)
    bank.sources.append("ccf")
    det640 = _detector(cfg, assets.models_dir, cfg.detector.imgsz)
    image_sprites(assets.images, det640, s, bank)
    bank.sources += [name for name, _ in assets.images]
    if assets.vtest is not None:
        from edge_app.tracking import make_tracker

        if assets.high_res_models is None:
            raise ValueError("sprite bank: vtest walkers need a detector exported at bank_imgsz "
                             "(BankAssets.high_res_models)")
        det = _detector(cfg, assets.high_res_models, s.bank_imgsz)
        tracker = make_tracker(dataclasses.replace(cfg.tracking, tracker="sort"))
        vtest_sprites(str(assets.vtest), det, tracker, s, bank)
        bank.sources.append("vtest.avi")
    return bank


def bank_version(folder: str | Path) -> Optional[int]:
    """The version of the bank saved in ``folder`` (None: no readable index)."""
    try:
        return int(json.loads((Path(folder) / "index.json").read_text()).get("version", 0))
    except (OSError, ValueError, TypeError, AttributeError):
        return None


def bank_folder(cfg, s: ScenesSettings, include_vtest: bool = True) -> Path:
    name = s.bank_dir if include_vtest else f"{s.bank_dir}-small"
    return Path(os.path.expanduser(cfg.export.cache_dir)) / name
