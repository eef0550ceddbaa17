"""``edge-app eval target --seq``: the per-identity protocol on a real video.

The loop's perception (detector at the profile's setting, the embedder's descriptors and
feature maps) is computed once per sequence for the frames a ``rate_hz`` loop takes and
kept in ``.cache/target-eval/`` (keyed by the models' sha256, the settings and the
video); each identity's run replays it through a fresh tracker and target stage
(edge_app.runtime.target_replay), with the training/scoring schedule the live workers have.
"""
from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict
from pathlib import Path
from typing import Optional

import numpy as np

from edge_app.eval.target_seq import (format_target_seq_table, identities, loop_frames, read_seqinfo,  # noqa: F401
                                      read_visible_gt, score_identity, summarise)

log = logging.getLogger(__name__)
CACHE_DIR = Path(".cache") / "target-eval"
THREAD_KEYS = ("intra_op_threads",)


def default_video(seq_dir: Path) -> Path:
    """``<seq>/<name>.mp4`` (TUD-Campus ships one), else an error naming --video."""
    for ext in (".mp4", ".avi", ".mkv"):
        for p in sorted(seq_dir.glob(f"*{ext}")):
            return p
    raise FileNotFoundError(f"{seq_dir}: no video in the sequence folder; give --video FILE")


def _cache_key(cfg, stages, video: Path, frames: list) -> str:
    st = video.stat()
    # thread counts do not change what the models output: a cache stays valid across them
    det = {k: v for k, v in asdict(cfg.detector).items() if k not in THREAD_KEYS}
    emb = {k: v for k, v in asdict(cfg.embedder).items() if k not in THREAD_KEYS}
    doc = {"detector": stages.detector.entry.sha256, "embedder": stages.embedder.entry.sha256,
           "det_settings": det, "emb_settings": emb,
           "min_box_px": cfg.tracking.min_box_px, "video": [video.name, st.st_size],
           "frames": frames, "version": 1}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]


def perceive_sequence(cfg, video: Path, frames: list, cache_dir: Path = CACHE_DIR) -> list:
    """Per loop frame: dict(frame, boxes, scores, keypoints, embeddings, maps), cached."""
    import cv2

    from edge_app.inference.embedder import Embedder
    from edge_app.inference.pose import PoseDetector
    from edge_app.runtime.stages import Stages
    from edge_app.tracking import sanitize_detections

    md = cfg.export.models_dir
    stages = Stages(detector=PoseDetector(md, cfg.detector, cfg.inference),
                    embedder=Embedder(md, cfg.embedder, cfg.inference))
    key = _cache_key(cfg, stages, video, frames)
    path = Path(cache_dir) / f"{video.stem}-{key}.npz"
    if path.is_file():
        return _load(path)
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise FileNotFoundError(f"{video}: OpenCV cannot open this video")
    want, out, k = set(frames), [], 0
    while len(out) < len(frames):
        ok, bgr = cap.read()
        if not ok:
            raise ValueError(f"{video}: ended at frame {k}; the sequence needs frame {frames[-1]}")
        if k in want:
            det, _ = sanitize_detections(stages.detector.detect(bgr, k), cfg.tracking.min_box_px)
            desc, maps = stages.embedder.embed(bgr, det.boxes, want_maps=True)
            keep = np.isfinite(desc).all(axis=1)
            out.append({"frame": k, "shape": np.array(bgr.shape), "boxes": det.boxes[keep],
                        "scores": det.scores[keep], "keypoints": det.keypoints[keep],
                        "embeddings": desc[keep], "maps": maps[keep]})
            if len(out) % 50 == 0:
                log.info("%s: perceived %d / %d loop frames", video.name, len(out), len(frames))
        k += 1
    cap.release()
    _save(path, out)
    return out


def _save(path: Path, frames: list) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    n = np.array([len(f["boxes"]) for f in frames])
    arrays = {name: np.concatenate([f[name] for f in frames]) for name in
              ("boxes", "scores", "keypoints", "embeddings", "maps")}
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, counts=n, frame=np.array([f["frame"] for f in frames]),
             shape=np.stack([f["shape"] for f in frames]), **arrays)
    tmp.replace(path)


def _load(path: Path) -> list:
    z = np.load(path)
    ends = np.cumsum(z["counts"])
    starts = ends - z["counts"]
    arrays = {name: z[name] for name in ("boxes", "scores", "keypoints", "embeddings", "maps")}
    return [{"frame": int(f), "shape": tuple(int(v) for v in s),
             **{name: a[b:e] for name, a in arrays.items()}}
            for f, s, b, e in zip(z["frame"], z["shape"], starts, ends)]


def eval_target_seq(seq_dir: str, cfg, video: Optional[str] = None, ids: Optional[list] = None,
                    min_frames: int = 50, perceived: Optional[list] = None,
                    cache_dir: str | Path = CACHE_DIR, tracked: Optional[list] = None) -> dict:
    """The per-identity protocol (module doc); returns the JSON figures. ``tracked``: the
    tracks of ``perceived`` (``target_replay.track_sequence``) when the caller has them."""
    from edge_app.runtime.target_replay import replay_identity

    seq = Path(seq_dir)
    info = read_seqinfo(seq)
    gt = read_visible_gt(seq)
    vpath = Path(video) if video else default_video(seq)
    rate = float(cfg.runtime.rate_hz)
    frames = loop_frames(info.length, info.fps, rate)
    if perceived is None:
        perceived = perceive_sequence(cfg, vpath, frames, Path(cache_dir))
    chosen = identities(gt, frames, min_frames)
    if ids:
        unknown = sorted(set(ids) - set(chosen))
        if unknown:
            raise ValueError(f"{seq / 'gt' / 'gt.txt'}: ids {unknown} have fewer than {min_frames} visible "
                             f"frames or do not exist (eligible: {chosen})")
        chosen = sorted(ids)
    per_id = []
    for pid in chosen:
        outcomes, extra = replay_identity(perceived, gt, pid, info.fps, cfg, video=vpath, tracked=tracked)
        start = extra["selected_gt_frame"]
        fig = score_identity(pid, outcomes, gt, cfg.eval.target_success_px,
                             start_frame=start if start is not None else 1)  # never selected: all misses
        fig.update(extra)
        per_id.append(fig)
    out = {"sequence": info.name, "video": str(vpath), "fps": info.fps, "rate_hz": rate,
           "loop_frames": len(frames), "min_frames": min_frames, **summarise(per_id), "per_identity": per_id}
    return out
