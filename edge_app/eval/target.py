"""Target re-ID evaluation: the ccf one-class protocol and the paper's success rate.

ccf protocol (../shared/data/reid/ccf): the target's crops p01..p10 and the distractors
nNN-01/-02 of moments 1-10 enter the memory manager one by one as they would on the
robot (positive, then the two negatives of each moment), with
``reid.workers.train_steps_per_sample`` training steps after each and more steps up to
``reid.ccf_train_steps``; then moments 11-14 (4 positives, 8 negatives) are classified at
``reid.target.delta_reid``. The crops are whole-person images without keypoints, so the
body parts come from the box bands (edge_app.reid.parts); no pose detector is run.
"""
from __future__ import annotations

import json
import re
import time
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from edge_app.reid.memory import MemoryManager
from edge_app.reid.ocbp import OnlineTrainer
from edge_app.reid.parts import finite_sample, part_features

CCF_NAME = re.compile(r"^(p(\d\d)|n(\d\d)-(\d\d))\.jpg$")
TRAIN_MOMENTS = range(1, 11)
TEST_MOMENTS = range(11, 15)


def load_ccf(ccf_dir: str | Path) -> dict:
    """``{name: (moment, is_target, bgr)}`` for every crop; clear errors for bad files."""
    d = Path(ccf_dir)
    if not d.is_dir():
        raise FileNotFoundError(f"{d}: ccf folder not found")
    out = {}
    for f in sorted(d.iterdir()):
        m = CCF_NAME.match(f.name)
        if not m:
            continue
        img = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"{f}: not a readable image")
        moment = int(m.group(2) or m.group(3))
        out[f.stem] = (moment, m.group(2) is not None, img)
    need = [f"p{k:02d}" for k in list(TRAIN_MOMENTS) + list(TEST_MOMENTS)]
    missing = [n for n in need if n not in out]
    if missing:
        raise ValueError(f"{d}: missing target crops {missing}")
    return out


def ccf_part_features(crops: dict, embedder, part_settings) -> dict:
    """``{name: (moment, is_target, feats [6, D], vis [6])}`` from the re-ID CNN's feature maps."""
    out = {}
    for name, (moment, is_target, img) in crops.items():
        h, w = img.shape[:2]
        box = np.array([[0.0, 0.0, w, h]], np.float32)
        _, maps = embedder.embed(img, box, want_maps=True)
        feats, vis = part_features(maps[0], box[0], None, img.shape, part_settings)
        out[name] = (moment, is_target, feats, vis)
    return out


def ccf_protocol(features: dict, reid_settings) -> dict:
    """Train on moments 1-10, classify 11-14; the figures (see module doc)."""
    s = reid_settings
    rng = np.random.default_rng(s.model.seed)
    memory = MemoryManager(s.memory, rng)
    trainer = None
    order = sorted((v[0], not v[1], k) for k, v in features.items() if v[0] in TRAIN_MOMENTS)
    step_ms, dropped = [], 0

    def train(n):
        for _ in range(n):
            pair = memory.next_pair()
            if pair is None:
                return
            t0 = time.perf_counter()
            trainer.step(pair.pos_feats, pair.pos_vis, pair.neg_feats, pair.neg_vis)
            step_ms.append((time.perf_counter() - t0) * 1000.0)

    for _, _, name in order:
        _, is_target, feats, vis = features[name]
        if not finite_sample(feats, vis):
            dropped += 1
            continue
        memory.add(feats, vis, is_target)
        if trainer is None:
            trainer = OnlineTrainer(feats.shape[1], s.model)
        train(s.workers.train_steps_per_sample)
    if trainer is None:
        raise ValueError("ccf: no usable training sample")
    train(max(s.ccf_train_steps - trainer.steps, 0))
    weights = trainer.snapshot()
    test = sorted(k for k, v in features.items() if v[0] in TEST_MOMENTS)
    probs = weights.score(np.stack([features[k][2] for k in test]), np.stack([features[k][3] for k in test]))
    labels = {k: int(features[k][1]) for k in test}
    scores = {k: round(float(p), 4) for k, p in zip(test, probs)}
    delta = s.target.delta_reid
    pred = {k: int(scores[k] > delta) for k in test}
    correct = sum(int(pred[k] == labels[k]) for k in test)
    pos = [k for k in test if labels[k]]
    neg = [k for k in test if not labels[k]]
    return {
        "correct": correct, "total": len(test), "scores": scores, "labels": labels, "predicted": pred,
        "positives_correct": sum(pred[k] for k in pos), "positives": len(pos),
        "negatives_correct": sum(1 - pred[k] for k in neg), "negatives": len(neg),
        "delta_reid": delta, "train_steps": trainer.steps, "diverged_steps": trainer.diverged,
        "dropped_samples": dropped, "memory": memory.stats(),
        "train_step_ms_mean": float(np.mean(step_ms)) if step_ms else None,
        "min_positive_score": min(scores[k] for k in pos) if pos else None,
        "max_negative_score": max(scores[k] for k in neg) if neg else None,
    }


def eval_ccf(ccf_dir: str, cfg, models_dir, json_path: Optional[str] = None, embedder=None) -> dict:
    """The ccf protocol end to end: crops -> re-ID CNN -> parts -> online OCBP -> figures."""
    if embedder is None:
        from edge_app.inference.embedder import Embedder

        embedder = Embedder(models_dir, cfg.embedder, cfg.inference)
    features = ccf_part_features(load_ccf(ccf_dir), embedder, cfg.reid.parts)
    figures = ccf_protocol(features, cfg.reid)
    figures["ccf_dir"] = str(ccf_dir)
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(figures, indent=2) + "\n")
    return figures


def success_rate(pred_boxes, true_boxes, px: float = 50.0) -> float:
    """Share of annotated frames whose predicted target box centre is within ``px`` of the
    true one (OCBP). Frames whose true box is None/NaN are not annotated; a missing
    prediction on an annotated frame is a failure."""
    if len(pred_boxes) != len(true_boxes):
        raise ValueError(f"success_rate: {len(pred_boxes)} predictions for {len(true_boxes)} frames")
    hits = total = 0
    for i, (p, t) in enumerate(zip(pred_boxes, true_boxes)):
        if t is None or not np.all(np.isfinite(np.asarray(t, np.float64))):
            continue
        t = np.asarray(t, np.float64)
        if t.shape != (4,):
            raise ValueError(f"success_rate: frame {i}: true box {t.tolist()} is not [x1, y1, x2, y2]")
        total += 1
        if p is None or not np.all(np.isfinite(np.asarray(p, np.float64))):
            continue
        p = np.asarray(p, np.float64)
        d = np.hypot((p[0] + p[2] - t[0] - t[2]) / 2.0, (p[1] + p[3] - t[1] - t[3]) / 2.0)
        hits += int(d <= px)
    if total == 0:
        raise ValueError("success_rate: no annotated frame")
    return hits / total


def format_target_table(figures: dict) -> str:
    """A small text table of ccf figures (and ``success_rate`` when present)."""
    lines = []
    if "scores" in figures:
        lines.append(f"ccf one-class protocol at delta_ReID {figures['delta_reid']}: "
                     f"{figures['correct']}/{figures['total']} correct "
                     f"(positives {figures['positives_correct']}/{figures['positives']}, "
                     f"negatives {figures['negatives_correct']}/{figures['negatives']})")
        lines.append(f"{'image':<10}{'truth':>7}{'score':>9}{'pred':>6}")
        for k in sorted(figures["scores"]):
            lines.append(f"{k:<10}{figures['labels'][k]:>7}{figures['scores'][k]:>9.4f}{figures['predicted'][k]:>6}")
    if "success_rate" in figures:
        lines.append(f"success rate (centre within {figures.get('success_px', 50)} px): {figures['success_rate']:.3f}")
    return "\n".join(lines)
