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

import re
import time
from pathlib import Path

import cv2
import numpy as np

from edge_app.eval.io import GT_TARGET, read_frames_jsonl, read_gt_target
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


def eval_ccf(ccf_dir: str, cfg, models_dir, embedder=None) -> dict:
    """The ccf protocol end to end: crops -> re-ID CNN -> parts -> online OCBP -> figures."""
    if embedder is None:
        from edge_app.inference.embedder import Embedder

        embedder = Embedder(models_dir, cfg.embedder, cfg.inference)
    features = ccf_part_features(load_ccf(ccf_dir), embedder, cfg.reid.parts)
    figures = ccf_protocol(features, cfg.reid)
    figures["ccf_dir"] = str(ccf_dir)
    return figures


def _finite_box(box, frame: int, which: str):
    """``box`` as a float [4] array; None when missing or not finite; another shape raises."""
    if box is None:
        return None
    b = np.asarray(box, np.float64)
    if not np.all(np.isfinite(b)):
        return None
    if b.shape != (4,):
        raise ValueError(f"success_rate: frame {frame}: {which} box {b.tolist()} is not [x1, y1, x2, y2]")
    return b


def centre_hits(pred_boxes, true_boxes, px: float = 50.0) -> list:
    """Per frame: True / False when the target is annotated (its predicted box centre is /
    is not within ``px`` of the true one), None when it is not (true box None/NaN). A
    missing prediction on an annotated frame is a failure."""
    if len(pred_boxes) != len(true_boxes):
        raise ValueError(f"success_rate: {len(pred_boxes)} predictions for {len(true_boxes)} frames")
    out = []
    for i, (p, t) in enumerate(zip(pred_boxes, true_boxes)):
        t = _finite_box(t, i, "true")
        if t is None:
            out.append(None)
            continue
        p = _finite_box(p, i, "predicted")
        if p is None:
            out.append(False)
            continue
        d = np.hypot((p[0] + p[2] - t[0] - t[2]) / 2.0, (p[1] + p[3] - t[1] - t[3]) / 2.0)
        out.append(bool(d <= px))
    return out


def success_rate(pred_boxes, true_boxes, px: float = 50.0) -> float:
    """Share of annotated frames whose predicted target box centre is within ``px`` of the
    true one (OCBP); see :func:`centre_hits`."""
    hits = [h for h in centre_hits(pred_boxes, true_boxes, px) if h is not None]
    if not hits:
        raise ValueError("success_rate: no annotated frame")
    return sum(hits) / len(hits)


def score_target(gt_target: dict, predicted: dict, success_px: float, render_hz: float) -> dict:
    """Success rate over the frames where the target is visible (:func:`success_rate`);
    losses, recoveries and the delay from the target's reappearance to its next success.
    ``gt_target``: frame -> true box or None; ``predicted``: frame -> box or None."""
    frames = sorted(gt_target)
    hits = centre_hits([predicted.get(f) for f in frames], [gt_target[f] for f in frames], success_px)
    ok_seq, delays, pending, prev_visible = [], [], None, True
    for f, ok in zip(frames, hits):
        if ok is None:
            prev_visible = False
            continue
        if not prev_visible and f != frames[0]:
            pending = f   # the target reappears: time until it is found again
        if pending is not None and ok:
            delays.append((f - pending) / render_hz)
            pending = None
        prev_visible = True
        ok_seq.append(ok)
    losses = sum(1 for a, b in zip(ok_seq, ok_seq[1:]) if a and not b)
    recoveries = sum(1 for a, b in zip(ok_seq, ok_seq[1:]) if not a and b)
    rate = success_rate([predicted.get(f) for f in frames], [gt_target[f] for f in frames], success_px) \
        if ok_seq else None
    return {"target_success_rate": rate, "target_frames": len(ok_seq),
            "target_successes": int(sum(ok_seq)), "target_losses": losses, "target_recoveries": recoveries,
            "reappearances_found": len(delays), "reappearances_missed": int(pending is not None),
            "reid_delay_s_mean": float(np.mean(delays)) if delays else None,
            "reid_delay_s_max": float(np.max(delays)) if delays else None}


def _find_run(sequence_dir: Path) -> tuple[Path, Path]:
    """(folder holding gt/target.txt, frames.jsonl) for a sequence folder or one of its runs."""
    for root in (sequence_dir, sequence_dir.parent):
        if (root / GT_TARGET).is_file():
            break
    else:
        raise FileNotFoundError(f"{sequence_dir / GT_TARGET}: no target annotation (frame,x,y,w,h rows)")
    if (sequence_dir / "frames.jsonl").is_file():
        return root, sequence_dir / "frames.jsonl"
    runs = sorted(sequence_dir.glob("run-*/frames.jsonl"))
    if not runs:
        raise FileNotFoundError(f"{sequence_dir}: no frames.jsonl here or in a run-*/ folder "
                                "(run `edge-app run --source ... --out DIR/run-NAME` first)")
    if len(runs) > 1:
        names = ", ".join(str(r.parent) for r in runs)
        raise ValueError(f"{sequence_dir}: {len(runs)} runs ({names}): pass one of them as --sequence")
    return root, runs[0]


def _target_boxes(records: dict, path: Path) -> dict:
    """1-based frame -> the reported target's box (None when no target or no such person)."""
    out = {}
    for idx, rec in records.items():
        tid = (rec.get("target") or {}).get("id")
        box = None
        if tid is not None:
            for p in rec.get("persons", []):
                if p.get("id") == tid:
                    box = np.asarray(p.get("box"), np.float64)
                    if box.shape != (4,):
                        raise ValueError(f"{path}: frame {idx}: person {tid} box {p.get('box')!r} "
                                         "is not [x1, y1, x2, y2]")
                    break
        out[idx + 1] = box
    return out


def eval_target_sequence(sequence_dir: str, cfg, models_dir=None) -> dict:
    """The paper's success rate of a finished run on a sequence with ``gt/target.txt``.

    ``sequence_dir`` holds ``gt/target.txt`` (``frame,x,y,w,h`` with 1-based frames, or
    ``frame,`` where the target is not visible) and ``frames.jsonl`` there or in its one
    ``run-*/`` folder; or it is that run folder itself. Scored by :func:`score_target`
    at ``cfg.eval.target_success_px``; a frame missing from frames.jsonl is a failure.
    ``models_dir`` is not needed to score a finished run (the CLI passes it)."""
    root, jsonl = _find_run(Path(sequence_dir))
    truth = read_gt_target(str(root))
    records = read_frames_jsonl(str(jsonl))
    predicted = _target_boxes(records, jsonl)
    rate_hz = float(cfg.runtime.rate_hz)
    times = sorted(rec["t"] for rec in records.values() if isinstance(rec.get("t"), (int, float)))
    if len(times) > 1 and times[-1] > times[0]:
        rate_hz = (len(times) - 1) / (times[-1] - times[0])   # the run's own frame rate
    fig = score_target(truth, predicted, cfg.eval.target_success_px, rate_hz)
    if fig["target_success_rate"] is None:
        raise ValueError(f"{root / 'gt' / 'target.txt'}: the target is visible in no frame")
    annotated = [f for f, b in truth.items() if b is not None]
    return {
        "target_success_rate": fig["target_success_rate"], "success_px": cfg.eval.target_success_px,
        "frames": len(truth), "correct": fig["target_successes"], "total": fig["target_frames"],
        "losses": fig["target_losses"], "recoveries": fig["target_recoveries"],
        "frames_missing": sum(1 for f in annotated if f not in predicted),
        "frames_jsonl": str(jsonl), **fig,
    }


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
    if "target_success_rate" in figures:
        lines.append(f"{figures.get('frames_jsonl', '')}")
        lines.append(f"success rate (centre within {figures.get('success_px', 50)} px): "
                     f"{figures['target_success_rate']:.3f} ({figures['correct']}/{figures['total']} frames "
                     f"with the target visible, of {figures['frames']}); losses {figures['losses']}, "
                     f"recoveries {figures['recoveries']}, frames missing from the run "
                     f"{figures['frames_missing']}")
    elif "success_rate" in figures:
        lines.append(f"success rate (centre within {figures.get('success_px', 50)} px): {figures['success_rate']:.3f}")
    return "\n".join(lines)
