"""Person retrieval and open-set verification on real gt crops -> bench/results/reid_retrieval.{json,md}.

Which descriptor can tell real people apart? Crops are the ground-truth boxes of
PETS09-S2L1 (vtest.avi) and TUD-Campus (its mp4), every ``--step``-th frame of each person
(at most ``--max-crops``), plus the ccf crops. For every descriptor variant:

1. Retrieval (as in the issue): every crop is a query against all crops at least
   ``--min-gap`` frames away from it (any person); mAP and rank-1 of the same person.
2. Open-set verification, the re-ID decision's situation: each person in turn is the
   target; its gallery is its crops in the first half of its visible frames, the "known"
   others are every other person's crops up to then (people seen beside it). Queries are
   crops at least ``--min-gap`` frames after the gallery ends: the target (positive), people
   seen before (known) and people first seen later (newcomers). The score is the margin
   max cosine to the target's gallery minus max cosine to the known others', averaged over
   K consecutive crops of the query person (track-level evidence). Reported: the share
   of the targets' returning crops accepted at the threshold that accepts no other person
   (TPR at zero false accepts), in-sample, and with the threshold carried over from the
   other sequence (held out).

Descriptors: the CNN's descriptor (MobileNetV2 global pool), centred on the mean of the
sequence's crops (stands for "everyone seen"), the final map pooled per horizontal stripe,
mid-level MobileNetV2 maps and the last layer before its ReLU6 (torch, bench only), and
colour statistics per body band (HSV histograms; Lab a/b chroma histograms and
grey-world-normalised chromaticity: illumination-robust), and combinations.

Usage: python bench/reid_retrieval.py [--step 5] [--max-crops 60] [--min-gap 40]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from edge_app.config import load_config  # noqa: E402
from edge_app.inference.embedder import Embedder  # noqa: E402
from edge_app.inference.colour import colour_descriptor  # noqa: E402
from edge_app.tracking.mot_io import read_gt  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
SEQS = {"PETS09-S2L1": Path.home() / ".cache" / "edge_app" / "data" / "vtest.avi",   # OpenCV's sample video
        "TUD-Campus": DATA / "mot15" / "TUD-Campus" / "TUD-Campus.mp4"}
CACHE = ROOT / "bench" / ".cache" / "reid_retrieval"
OUT = ROOT / "bench" / "results"
# MobileNetV2 feature blocks whose outputs are tried as mid-level maps (index into .features)
MID_BLOCKS = {"block13_96_s16": 13, "block16_160_s32": 16, "block17_320_s32": 17}


def sample_crops(seq: str, step: int, max_crops: int) -> list:
    """``[(person id, gt frame, bgr crop)]``: every ``step``-th visible frame per person."""
    gt = read_gt(str(DATA / "mot15" / seq / "gt" / "gt.txt"))
    want: dict = {}
    for pid in np.unique(gt.ids):
        rows = np.flatnonzero(gt.ids == pid)
        rows = rows[np.argsort(gt.frames[rows])][::step][:max_crops]
        for r in rows:
            want.setdefault(int(gt.frames[r]), []).append((int(pid), gt.tlwh[r]))
    cap = cv2.VideoCapture(str(SEQS[seq]))
    if not cap.isOpened():
        raise FileNotFoundError(f"{SEQS[seq]}: OpenCV cannot open this video (vtest.avi: see shared/data/README.md)")
    out, k = [], 0
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        for pid, (x, y, w, h) in want.get(k + 1, []):     # video frame k = gt frame k + 1
            x1, y1 = max(int(x), 0), max(int(y), 0)
            x2, y2 = min(int(x + w), bgr.shape[1]), min(int(y + h), bgr.shape[0])
            if x2 - x1 >= 8 and y2 - y1 >= 16:
                out.append((pid, k + 1, bgr[y1:y2, x1:x2].copy()))
        k += 1
    cap.release()
    return out


def torch_maps(cfg, crops: list, height: int, width: int) -> dict:
    """Mid-level MobileNetV2 maps and the final layer before ReLU6, per crop (global means
    and 4-stripe means), from the same weights the ONNX graph was exported from."""
    import torch

    from export.reid_cnn import build_torch_model

    model, _ = build_torch_model(cfg)
    model.eval()
    feats = model.net.features
    got: dict = {}
    # clone: the ReLU6 after the BN runs in place and would clip the captured map
    hooks = [feats[i].register_forward_hook(lambda m, a, o, n=n: got.__setitem__(n, o.detach().clone()))
             for n, i in MID_BLOCKS.items()]
    last = feats[-1]   # conv, BN, ReLU6: the BN output is the pre-activation map
    hooks.append(last[1].register_forward_hook(lambda m, a, o: got.__setitem__("final_preact", o.detach().clone())))
    out = {n: [] for n in list(MID_BLOCKS) + ["final_preact"]}
    with torch.no_grad():
        for s in range(0, len(crops), 32):
            batch = np.stack([cv2.resize(c, (width, height))[..., ::-1].transpose(2, 0, 1)
                              for c in crops[s:s + 32]]).astype(np.float32)
            model(torch.from_numpy(batch))
            for n in out:
                out[n].append(got[n].numpy())
    for h in hooks:
        h.remove()
    return {n: np.concatenate(v) for n, v in out.items()}


def stripes(maps: np.ndarray, n: int) -> np.ndarray:
    """``[N, n, C]`` means over ``n`` horizontal stripes of ``[N, C, h, w]`` maps."""
    h = maps.shape[2]
    edges = np.linspace(0, h, n + 1).round().astype(int)
    return np.stack([maps[:, :, a:max(b, a + 1)].mean(axis=(2, 3)) for a, b in zip(edges[:-1], edges[1:])], axis=1)


def l2(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)


def prep(x: np.ndarray, centre: bool) -> np.ndarray:
    """``[N, P, D]`` part vectors -> L2 per part (after removing the mean over crops)."""
    x = x.astype(np.float64)
    if x.ndim == 2:
        x = x[:, None]
    x = l2(x)
    if centre:
        x = l2(x - x.mean(axis=0, keepdims=True))
    return x


def whiten(x: np.ndarray, dims: int = 32, shrink: float = 1.0) -> np.ndarray:
    """PCA whitening per part over all the sequence's crops (stands for everyone seen):
    the top ``dims`` directions, each divided by sqrt(its variance + shrink * mean variance)."""
    x = l2(x.astype(np.float64) if x.ndim == 3 else x[:, None].astype(np.float64))
    out = []
    for p in range(x.shape[1]):
        a = x[:, p] - x[:, p].mean(axis=0)
        _, s, vt = np.linalg.svd(a, full_matrices=False)
        d = min(dims, len(s))
        var = s[:d] ** 2 / len(a)
        out.append(a @ vt[:d].T / np.sqrt(var + shrink * var.mean()))
    return l2(np.stack(out, axis=1))


def sim_matrix(parts: list) -> np.ndarray:
    """Mean over parts (and over the listed descriptors) of the cosine between crops."""
    total = None
    for x, w in parts:
        s = np.einsum("ipd,jpd->ij", x, x) / x.shape[1]
        total = w * s if total is None else total + w * s
    return total / sum(w for _, w in parts)


def retrieval(sim: np.ndarray, pid: np.ndarray, frame: np.ndarray, min_gap: int) -> dict:
    aps, top1 = [], []
    for q in range(len(pid)):
        g = np.abs(frame - frame[q]) >= min_gap
        g[q] = False
        rel = (pid == pid[q]) & g
        if not rel.any() or not g.any():
            continue
        order = np.argsort(-sim[q, g], kind="stable")
        hits = rel[g][order]
        ranks = np.flatnonzero(hits) + 1
        aps.append(float(np.mean(np.arange(1, len(ranks) + 1) / ranks)))
        top1.append(bool(hits[0]))
    return {"mAP": round(float(np.mean(aps)), 3), "rank1": round(float(np.mean(top1)), 3), "queries": len(aps)}


def verification(sim: np.ndarray, pid: np.ndarray, frame: np.ndarray, min_gap: int, k: int,
                 negatives: str = "known") -> dict:
    """Track-level margins of the target's returning crops and of everyone else's (known /
    newcomer), one target at a time (module doc). ``negatives``: "known" = the others seen
    up to the gallery's end; "all" = everyone else seen up to the query's frame (also while
    the target was away), except the query person itself (its own track)."""
    pos, known, new = [], [], []
    first_seen = {q: frame[pid == q].min() for q in np.unique(pid)}
    for p in np.unique(pid):
        mine = np.flatnonzero(pid == p)
        fr = np.sort(frame[mine])
        if len(fr) < 4:
            continue
        cut = fr[len(fr) // 2 - 1]
        gal = mine[frame[mine] <= cut]
        for q in np.unique(pid):
            qs = np.flatnonzero((pid == q) & (frame >= cut + min_gap))
            qs = qs[np.argsort(frame[qs])]
            if not len(qs):
                continue
            m = []
            for i in qs:
                horizon = cut if negatives == "known" else frame[i] - 1
                oth = (pid != p) & (pid != q) & (frame <= horizon)
                m.append(sim[i, gal].max() - (sim[i, oth].max() if oth.any() else -1.0))
            m = np.asarray(m)
            tr = np.convolve(m, np.ones(k) / k, mode="valid") if len(m) >= k else m[:0]
            (pos if q == p else known if first_seen[q] <= cut else new).extend(tr.tolist())
    return {"pos": np.asarray(pos), "known": np.asarray(known), "new": np.asarray(new)}


def far_tpr(v: dict, far: float) -> float:
    neg = np.concatenate([v["known"], v["new"]])
    if not len(v["pos"]) or not len(neg):
        return float("nan")
    return round(float(np.mean(v["pos"] > np.quantile(neg, 1 - far))), 3)


def tpr_at_zero(v: dict, thr=None) -> dict:
    neg = np.concatenate([v["known"], v["new"]])
    t = float(neg.max()) if thr is None else thr
    out = {"threshold": round(t, 4), "tpr": round(float(np.mean(v["pos"] > t)), 3) if len(v["pos"]) else None,
           "false_accepts": int(np.sum(neg > t)), "pos": len(v["pos"]), "neg": len(neg)}
    out["max_known"] = round(float(v["known"].max()), 3) if len(v["known"]) else None
    out["max_new"] = round(float(v["new"].max()), 3) if len(v["new"]) else None
    return out


def features(cfg, emb, seq_crops: list) -> dict:
    """Every base descriptor of ``[(person, frame, crop)]``."""
    pid = np.array([c[0] for c in seq_crops])
    frame = np.array([c[1] for c in seq_crops])
    imgs = [c[2] for c in seq_crops]
    desc, maps = [], []
    for img in imgs:
        h, w = img.shape[:2]
        d, m = emb.embed(img, np.array([[0, 0, w, h]], np.float32), want_maps=True)
        desc.append(d[0])
        maps.append(m[0])
    f = {"pid": pid, "frame": frame, "cnn": np.stack(desc), "map": np.stack(maps)}
    f.update(torch_maps(cfg, imgs, emb.height, emb.width))
    for space in ("hsv", "lab", "chroma"):
        f[f"colour_{space}"] = np.stack([colour_descriptor(img, space=space) for img in imgs])
    return f


def variants(f: dict) -> dict:
    """name -> list of (part vectors [N, P, D], weight)."""
    m = f["map"]
    v = {
        "cnn": [(prep(f["cnn"], False), 1.0)],
        "cnn centred": [(prep(f["cnn"], True), 1.0)],
        "map 4 stripes": [(prep(stripes(m, 4), False), 1.0)],
        "map 4 stripes centred": [(prep(stripes(m, 4), True), 1.0)],
        "map 8 rows centred": [(prep(stripes(m, 8), True), 1.0)],
        "cnn whitened (PCA 32)": [(whiten(f["cnn"]), 1.0)],
        "map 4 stripes whitened (PCA 32)": [(whiten(stripes(m, 4)), 1.0)],
        "final pre-ReLU6 centred": [(prep(f["final_preact"].mean(axis=(2, 3)), True), 1.0)],
        "final pre-ReLU6 4 stripes centred": [(prep(stripes(f["final_preact"], 4), True), 1.0)],
    }
    for n in MID_BLOCKS:
        v[f"{n} centred"] = [(prep(f[n].mean(axis=(2, 3)), True), 1.0)]
        v[f"{n} 4 stripes centred"] = [(prep(stripes(f[n], 4), True), 1.0)]
    for space in ("hsv", "lab", "chroma"):
        c = f[f"colour_{space}"]
        v[f"colour {space}"] = [(prep(c, False), 1.0)]
        v[f"colour {space} centred"] = [(prep(c, True), 1.0)]
    best_cnn = prep(stripes(m, 4), True)
    for space in ("hsv", "lab", "chroma"):
        v[f"map 4 stripes centred + colour {space} centred"] = [(best_cnn, 1.0), (prep(f[f"colour_{space}"], True), 1.0)]
    v["block16 4 stripes centred + colour lab centred"] = [(prep(stripes(f["block16_160_s32"], 4), True), 1.0),
                                                           (prep(f["colour_lab"], True), 1.0)]
    return v


def ocbp_verification(f: dict, reid_settings, min_gap: int, ks) -> dict:
    """OCBP's own decision on the same targets (module doc's verification): six band parts
    pooled from the final map (no keypoints on gt crops), the live memory manager and online
    transformer; samples in frame order up to the gallery's end, the target's crops alternating
    with another person's (round robin over those seen by then), ``train_steps_per_sample``
    steps after each. Scores averaged over K crops of a track; {K: {pos, known, new}}."""
    from edge_app.reid.memory import MemoryManager
    from edge_app.reid.ocbp import OnlineTrainer
    from edge_app.reid.parts import part_features

    s = reid_settings
    pid, frame = f["pid"], f["frame"]
    box = np.array([0.0, 0.0, 128.0, 256.0])
    parts = [part_features(m, box, None, (256, 128, 3), s.parts) for m in f["map"]]
    feats, vis = np.stack([p[0] for p in parts]), np.stack([p[1] for p in parts])
    first_seen = {q: frame[pid == q].min() for q in np.unique(pid)}
    out = {k: {"pos": [], "known": [], "new": []} for k in ks}
    for p in np.unique(pid):
        mine = np.flatnonzero(pid == p)
        mine = mine[np.argsort(frame[mine])]
        if len(mine) < 4:
            continue
        cut = frame[mine[len(mine) // 2 - 1]]
        rng = np.random.default_rng(s.model.seed)
        memory, trainer, turn = MemoryManager(s.memory, rng), None, 0
        for i in mine[frame[mine] <= cut]:
            others = np.flatnonzero((pid != p) & (frame <= frame[i]))
            samples = [(i, True)] + ([(others[turn % len(others)], False)] if len(others) else [])
            turn += 1
            for j, positive in samples:
                memory.add(feats[j], vis[j], positive)
                trainer = trainer or OnlineTrainer(feats.shape[2], s.model)
                for _ in range(s.workers.train_steps_per_sample):
                    pair = memory.next_pair()
                    if pair is not None:
                        trainer.step(pair.pos_feats, pair.pos_vis, pair.neg_feats, pair.neg_vis)
        weights = trainer.snapshot()
        for q in np.unique(pid):
            qs = np.flatnonzero((pid == q) & (frame >= cut + min_gap))
            qs = qs[np.argsort(frame[qs])]
            if not len(qs):
                continue
            sc = weights.score(feats[qs], vis[qs])
            for k in ks:
                tr = np.convolve(sc, np.ones(k) / k, mode="valid") if len(sc) >= k else sc[:0]
                out[k]["pos" if q == p else "known" if first_seen[q] <= cut else "new"].extend(tr.tolist())
    return {k: {n: np.asarray(v) for n, v in d.items()} for k, d in out.items()}


FIRST_FLOORS = (0.0, 0.1, 0.2, 0.3, 0.4)
DEPARTURE_FLOORS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.7)   # 0.7: the decision's calib_margin
FIRST_DESCRIPTORS = ("cnn centred", "map 4 stripes centred", "block16_160_s32 4 stripes centred",
                     "colour hsv centred", "map 4 stripes centred + colour hsv centred")


def first_acceptance(sim: np.ndarray, pid: np.ndarray, frame: np.ndarray, min_gap: int, k: int, floor: float) -> dict:
    """The decision as it happens: per target, the K-crop windows of every person after the
    gallery (+ min_gap) in time order; the first window whose margin (negatives: everyone
    else seen so far) is above ``floor`` and above every other person's earlier window in
    this absence is the re-identification. Counts of targets: correct, wrong, none."""
    out = {"correct": [], "wrong": [], "none": []}
    for p in np.unique(pid):
        mine = np.flatnonzero(pid == p)
        fr = np.sort(frame[mine])
        if len(fr) < 4:
            continue
        cut = fr[len(fr) // 2 - 1]
        gal = mine[frame[mine] <= cut]
        events = []
        for q in np.unique(pid):
            qs = np.flatnonzero((pid == q) & (frame >= cut + min_gap))
            qs = qs[np.argsort(frame[qs])]
            m = []
            for i in qs:
                oth = (pid != p) & (pid != q) & (frame <= frame[i] - 1)
                m.append(sim[i, gal].max() - (sim[i, oth].max() if oth.any() else -1.0))
            events += [(frame[qs[j]], int(q), float(np.mean(m[j - k + 1:j + 1]))) for j in range(k - 1, len(m))]
        best_other, got = -np.inf, None
        for _, q, m in sorted(events):
            if m > floor and m > best_other:
                got = q
                break
            if q != p:
                best_other = max(best_other, m)
        key = "none" if got is None else "correct" if got == p else "wrong"
        out[key].append(int(p) if got in (None, p) else f"{int(p)}->{got}")
    return out


def detector_boxes(npz: Path) -> dict:
    """The target protocol's perception cache of PETS09-S2L1 (the profile's detector at the
    loop's 5 Hz frames, descriptors, maps): each detection labelled with the gt person its box
    matches (Hungarian, IoU >= 0.5; unmatched ones dropped), and each loop frame's time."""
    from scipy.optimize import linear_sum_assignment

    z = np.load(npz)
    gt = read_gt(str(DATA / "mot15" / "PETS09-S2L1" / "gt" / "gt.txt"))
    ends = np.cumsum(z["counts"])
    pid = np.full(len(z["boxes"]), -1)
    loop = np.repeat(np.arange(len(z["counts"])), z["counts"])
    for f, s, e in zip(z["frame"], ends - z["counts"], ends):
        rows = np.flatnonzero(gt.frames == f + 1)           # video frame k = gt frame k + 1
        if not len(rows) or e == s:
            continue
        g = np.concatenate([gt.tlwh[rows, :2], gt.tlwh[rows, :2] + gt.tlwh[rows, 2:]], axis=1)
        b = z["boxes"][s:e].astype(np.float64)
        lo, hi = np.maximum(b[:, None, :2], g[None, :, :2]), np.minimum(b[:, None, 2:], g[None, :, 2:])
        inter = np.prod(np.clip(hi - lo, 0, None), axis=2)
        iou = inter / (np.prod(b[:, 2:] - b[:, :2], 1)[:, None] + np.prod(g[:, 2:] - g[:, :2], 1)[None] - inter)
        r, c = linear_sum_assignment(-iou)
        ok = iou[r, c] >= 0.5
        pid[s + r[ok]] = gt.ids[rows[c[ok]]]
    keep = pid >= 0
    t = np.concatenate([[0.0], np.cumsum(np.diff(z["frame"]) / 7.0)])   # PETS09 is 7 fps
    return {"pid": pid[keep], "loop": loop[keep], "t": t, "cnn": z["embeddings"][keep], "map": z["maps"][keep]}


def departures(sim: np.ndarray, d: dict, min_s: float, k: int, floor: float) -> dict:
    """First acceptance (as :func:`first_acceptance`) after every departure of a person on
    the detector's boxes: a gap of >= ``min_s`` between its detections (it comes back) and its
    last detection when >= ``min_s`` before the end (it never does: any acceptance is wrong).
    Gallery: all its detections before; negatives: everyone else detected so far."""
    pid, loop, t = d["pid"], d["loop"], d["t"]
    out = {"returns": 0, "exits": 0, "correct": [], "wrong": []}
    for p in np.unique(pid):
        idx = np.flatnonzero(pid == p)
        seen = np.unique(loop[idx])
        gaps = [(a, True) for a, b in zip(seen[:-1], seen[1:]) if t[b] - t[a] >= min_s]
        if t[-1] - t[seen[-1]] >= min_s:
            gaps.append((seen[-1], False))
        for a, back in gaps:
            out["returns" if back else "exits"] += 1
            gal = idx[loop[idx] <= a]
            q = np.flatnonzero(loop > a)
            q = q[np.argsort(loop[q], kind="stable")]
            windows, best, got = {}, -np.inf, None
            for i in q:
                oth = (pid != p) & (pid != pid[i]) & (loop < loop[i])
                windows.setdefault(pid[i], []).append(sim[i, gal].max() - (sim[i, oth].max() if oth.any() else -1.0))
                if len(windows[pid[i]]) < k:
                    continue
                m = float(np.mean(windows[pid[i]][-k:]))
                if m > floor and m > best:
                    got = int(pid[i])
                    break
                if pid[i] != p:
                    best = max(best, m)
            if got == p:
                out["correct"].append(int(p))
            elif got is not None:
                out["wrong"].append(f"{int(p)}->{got}")
    return out


def ridge_verification(f: dict, min_gap: int, ks, lam: float = 1.0) -> dict:
    """A metric learned from the target vs everyone else seen: class-balanced kernel ridge
    regression to +1 (the target's gallery) / -1 (the others' crops up to the gallery's end) on
    centred 4-stripe map + HSV band features; the queries' outputs averaged over K crops."""
    pid, frame = f["pid"], f["frame"]
    x = np.concatenate([prep(stripes(f["map"], 4), True).reshape(len(pid), -1) / 2.0,
                        prep(f["colour_hsv"], True).reshape(len(pid), -1) / np.sqrt(3.0)], axis=1)
    first_seen = {q: frame[pid == q].min() for q in np.unique(pid)}
    out = {k: {"pos": [], "known": [], "new": []} for k in ks}
    for p in np.unique(pid):
        fr = np.sort(frame[pid == p])
        if len(fr) < 4:
            continue
        cut = fr[len(fr) // 2 - 1]
        train = np.flatnonzero(frame <= cut)
        y = np.where(pid[train] == p, 1.0, -1.0)
        if (y > 0).sum() < 2 or (y < 0).sum() < 2:
            continue
        w8 = np.where(y > 0, 0.5 / (y > 0).sum(), 0.5 / (y < 0).sum()) * len(y)
        a = x[train]
        alpha = np.linalg.solve((a @ a.T) * w8[:, None] + lam * np.eye(len(y)), w8 * y)
        w = a.T @ alpha
        for q in np.unique(pid):
            qs = np.flatnonzero((pid == q) & (frame >= cut + min_gap))
            sc = x[qs[np.argsort(frame[qs])]] @ w
            for k in ks:
                tr = np.convolve(sc, np.ones(k) / k, mode="valid") if len(sc) >= k else sc[:0]
                out[k]["pos" if q == p else "known" if first_seen[q] <= cut else "new"].extend(tr.tolist())
    return {k: {n: np.asarray(v) for n, v in d.items()} for k, d in out.items()}


def ccf_figures(sim: np.ndarray, is_target: np.ndarray, moment: np.ndarray) -> dict:
    """ccf protocol by nearest neighbour: margin = max cosine to the target's crops of moments
    1-10 minus max cosine to the others' of moments 1-10; correct = margin > 0 on a target
    crop of moments 11-14, <= 0 on another's; separable = every target test crop above every other."""
    train, test = moment <= 10, moment >= 11
    m = sim[:, train & is_target].max(axis=1) - sim[:, train & ~is_target].max(axis=1)
    pos, neg = m[test & is_target], m[test & ~is_target]
    return {"correct": int(np.sum(pos > 0) + np.sum(neg <= 0)), "of": int(test.sum()),
            "separable": bool(pos.min() > neg.max()), "min_pos": round(float(pos.min()), 3),
            "max_neg": round(float(neg.max()), 3)}


def ccf_features(cfg, emb) -> dict:
    from edge_app.eval.target import load_ccf

    crops = load_ccf(DATA / "reid" / "ccf")
    f = features(cfg, emb, [(int(t), m, img) for m, t, img in crops.values()])
    return f


def run(args) -> dict:
    cfg = load_config(args.config)
    emb = Embedder(ROOT / "models", cfg.embedder, cfg.inference)
    CACHE.mkdir(parents=True, exist_ok=True)
    per_seq = {}
    for seq in SEQS:
        step = args.tud_step if seq == "TUD-Campus" else args.step
        path = CACHE / f"{seq}-s{step}-m{args.max_crops}.npz"
        if path.is_file():
            f = dict(np.load(path))
        else:
            f = features(cfg, emb, sample_crops(seq, step, args.max_crops))
            np.savez(path, **f)
        per_seq[seq] = f
    path = CACHE / "ccf.npz"
    ccf = dict(np.load(path)) if path.is_file() else ccf_features(cfg, emb)
    np.savez(path, **ccf)
    results = {}
    for name, parts in variants(ccf).items():
        results.setdefault(name, {})["ccf"] = ccf_figures(sim_matrix(parts), ccf["pid"] == 1, ccf["frame"])
    for seq, f in per_seq.items():
        for k, v in ocbp_verification(f, cfg.reid, args.min_gap, args.k).items():
            results.setdefault("OCBP score (6 band parts of the final map)", {}).setdefault(seq, {})[f"K{k}-known"] = v
        for k, v in ridge_verification(f, args.min_gap, args.k).items():
            results.setdefault("one-vs-rest ridge (4 stripes + HSV, centred)", {}).setdefault(seq, {})[f"K{k}-known"] = v
        for name, parts in variants(f).items():
            sim = sim_matrix(parts)
            r = retrieval(sim, f["pid"], f["frame"], args.min_gap)
            for k in args.k:
                for neg in ("known", "all"):
                    r[f"K{k}-{neg}"] = verification(sim, f["pid"], f["frame"], args.min_gap, k, neg)
            results.setdefault(name, {})[seq] = r
    f = per_seq["PETS09-S2L1"]
    vs = variants(f)
    first = {name: {str(fl): first_acceptance(sim_matrix(vs[name]), f["pid"], f["frame"], args.min_gap, 5, fl)
                    for fl in FIRST_FLOORS} for name in FIRST_DESCRIPTORS}
    det = {}   # per perception cache of the target protocol (one per detector setting it was made with)
    for cache in sorted((ROOT / ".cache" / "target-eval").glob("vtest-*.npz")):
        d = detector_boxes(cache)
        det[cache.name] = {}
        for name, x in (("cnn centred", prep(d["cnn"], True)), ("map 4 stripes centred", prep(stripes(d["map"], 4), True))):
            sim = sim_matrix([(x, 1.0)])
            det[cache.name][name] = {f"K{k} floor {fl}": departures(sim, d, 5.0, k, fl)
                                     for k in (3, 5) for fl in DEPARTURE_FLOORS}
    return {"results": results, "first": first, "departures": det, "people": {s: int(len(np.unique(f["pid"]))) for s, f in per_seq.items()},
            "crops": {s: int(len(f["pid"])) for s, f in per_seq.items()}}


def report(res: dict, args) -> tuple:
    seqs = list(SEQS)
    lines = ["# Person retrieval and open-set verification on gt crops", "",
             f"Command: `python bench/reid_retrieval.py --step {args.step} --tud-step {args.tud_step} "
             f"--max-crops {args.max_crops} --min-gap {args.min_gap}`. Crops: "
             + ", ".join(f"{s} {res['crops'][s]} of {res['people'][s]} people" for s in seqs) + ".", "",
             "## Retrieval (every crop a query against all crops >= min-gap frames away)", "",
             "ccf: nearest-neighbour margin (target crops of moments 1-10 vs the others'), correct of 12 "
             "at margin 0, and whether every target test crop is above every other (separable).", "",
             "| descriptor | " + " | ".join(f"{s} mAP / rank-1" for s in seqs) + " | ccf correct, separable |",
             "|---|" + "---|" * (len(seqs) + 1)]
    js = {}
    for name, per in res["results"].items():
        js[name] = {s: {} for s in seqs}
        if "ccf" not in per:     # the OCBP row: verification only
            continue
        c = per["ccf"]
        lines.append(f"| {name} | " + " | ".join(f"{per[s]['mAP']:.3f} / {per[s]['rank1']:.3f}" for s in seqs)
                     + f" | {c['correct']}/{c['of']}, {'yes' if c['separable'] else 'no'} |")
        js[name] = {s: {"mAP": per[s]["mAP"], "rank1": per[s]["rank1"]} for s in seqs}
        js[name]["ccf"] = c
    for s in seqs:
        other = [o for o in seqs if o != s][0]
        lines += ["", f"## Open-set verification, {s} (each person the target in turn; module doc)", "",
                  "TPR@0: share of the target's returning track-level margins above every other person's "
                  "(the threshold that accepts no one else, in-sample); held out: at the threshold that "
                  f"accepted no one else on {other} (TPR, false accepts); TPR@1%: at 1 % false accepts. "
                  "known = negatives are the people seen before the gallery ended; all = everyone else seen "
                  "up to the query (not the query's own person). max pos / known / new: highest margin of the "
                  "target / a person seen before / a person first seen later. The OCBP row's figures are its "
                  "scores (0-1), not margins: trained on the target's gallery vs the people seen by then; the "
                  "ridge row's are its regression outputs (+1 target, -1 others).", "",
                  "| descriptor | K | negatives | TPR@0 | held out TPR, false accepts | TPR@1% | max pos | max known | max new |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for name, per in res["results"].items():
            for k in args.k:
                for neg in ("known", "all"):
                    if f"K{k}-{neg}" not in per[s]:
                        continue
                    v = per[s][f"K{k}-{neg}"]
                    ins = tpr_at_zero(v)
                    held = tpr_at_zero(v, tpr_at_zero(per[other][f"K{k}-{neg}"])["threshold"])
                    mp = round(float(v["pos"].max()), 3) if len(v["pos"]) else None
                    row = {"tpr_at_0": ins["tpr"], "held_out_tpr": held["tpr"], "held_out_false_accepts":
                           held["false_accepts"], "tpr_at_far_1pct": far_tpr(v, 0.01), "max_pos": mp,
                           "max_known": ins["max_known"], "max_new": ins["max_new"], "pos": ins["pos"], "neg": ins["neg"]}
                    if name.startswith("OCBP"):
                        at = tpr_at_zero(v, 0.8)
                        row.update(at_delta_reid_tpr=at["tpr"], at_delta_reid_false_accepts=at["false_accepts"])
                        lines.append(f"| {name} at delta_reid 0.8 | {k} | {neg} | TPR {at['tpr']}, false accepts "
                                     f"{at['false_accepts']} of {at['neg']} | | | | | |")
                    js[name][s][f"K{k}-{neg}"] = row
                    lines.append(f"| {name} | {k} | {neg} | {row['tpr_at_0']} | {row['held_out_tpr']}, "
                                 f"{row['held_out_false_accepts']} | {row['tpr_at_far_1pct']} | {mp} | "
                                 f"{row['max_known']} | {row['max_new']} |")
    lines += ["", "## First acceptance per target, PETS09-S2L1 (K 5, negatives: everyone seen so far)", "",
              "The decision as it happens (`first_acceptance`): the first track window above the floor and "
              "above every other person's earlier window in the absence re-identifies. Targets (of 19) "
              "correct / wrong (target -> person taken) / none. Floors chosen and reported on PETS09 "
              "(TUD-Campus has no return 40 frames after a gallery).", "",
              "| descriptor | " + " | ".join(f"floor {fl}" for fl in FIRST_FLOORS) + " |",
              "|---|" + "---|" * len(FIRST_FLOORS)]
    for name, per in res["first"].items():
        cells = [f"{len(v['correct'])} / {len(v['wrong'])} / {len(v['none'])}"
                 + (f" ({', '.join(v['wrong'])})" if v["wrong"] else "") for v in per.values()]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    js["first_acceptance"] = res["first"]
    for cache, per_desc in res["departures"].items():
        any_row = next(iter(per_desc["cnn centred"].values()))
        lines += ["", f"## The same rule on the detector's boxes, PETS09-S2L1 (`.cache/target-eval/{cache}`)", "",
                  "Detections at the loop's 5 Hz frames from the target protocol's perception cache (the "
                  "vtest-demo detector as it was when the cache was made), each labelled with the gt person its "
                  f"box matches (IoU >= 0.5). After every departure of a person for >= 5 s: {any_row['returns']} "
                  f"returns (gaps) and {any_row['exits']} exits (never back: any acceptance is wrong); gallery = "
                  "all its detections before, negatives = everyone else detected so far, K-detection windows per "
                  "person. Correct (returns re-acquired) / wrong (someone else taken).", "",
                  "| descriptor | K, floor | correct | wrong |", "|---|---|---|---|"]
        for name, per in per_desc.items():
            for key, v in per.items():
                lines.append(f"| {name} | {key} | {len(v['correct'])} ({', '.join(map(str, v['correct']))}) | "
                             f"{len(v['wrong'])} ({', '.join(v['wrong'])}) |")
    js["departures"] = res["departures"]
    return "\n".join(lines) + "\n", js


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "config" / "profiles" / "vtest-demo.yaml"))
    ap.add_argument("--step", type=int, default=5, help="PETS09 (7 fps): every step-th gt frame of a person")
    ap.add_argument("--tud-step", type=int, default=2, help="TUD-Campus (25 fps, 71 frames)")
    ap.add_argument("--max-crops", type=int, default=60)
    ap.add_argument("--min-gap", type=int, default=40)
    ap.add_argument("--k", type=int, nargs="+", default=[1, 5])
    args = ap.parse_args()
    res = run(args)
    md, js = report(res, args)
    (OUT / "reid_retrieval.md").write_text(md)
    (OUT / "reid_retrieval.json").write_text(json.dumps(js, indent=1) + "\n")
    print(md)


if __name__ == "__main__":
    main()
