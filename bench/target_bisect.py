"""Replay one bench/target.py configuration on PETS09-S2L1 / TUD-Campus with the checkout's own
library, the tracker run once per sequence (its tracks do not depend on the target), for a
cheap bisection of a row across commits. Works on checkouts whose bench/target.py and
runtime.target_replay predate `target_replay.track_sequence`: the tracker is replaced by one
that returns the precomputed tracks frame by frame. Shared tracks are the tracker's without a
target, so the target's birth hint (reid.target.birth_hint, which makes the tracks depend on
the target) is off in every row here: a row's figures are those of bench/target.py's row with
``birth_hint: false``.

    cd <checkout> && PYTHONPATH=$PWD python <this file> ocbp --jobs 2 --json OUT.json

Run from the checkout (its bench/target.py gives the configuration; its .cache/target-eval the
perception). Prints wrong / correct re-identifications and each identity's re-IDs.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

CHECKOUT = Path.cwd()
sys.path.insert(0, str(CHECKOUT))
sys.path.insert(0, str(CHECKOUT / "bench"))
_TRACKS: dict = {}   # seq -> {frame index: tracks}, set before the pool forks


class _Replayed:
    """A tracker that returns the sequence's precomputed tracks (bench.target_bisect)."""
    reads_image = False

    def __init__(self, per_frame: dict):
        self.per_frame = per_frame

    def update(self, detections, frame=None):
        return list(self.per_frame[frame.index])


def _perturb(perceived: list, noise: float, seed: int) -> list:
    """Descriptors and feature maps times (1 + noise * N(0, 1)): float noise of the size a
    different export, thread count or library version gives, to see how stable a row is."""
    import numpy as np

    rng = np.random.default_rng(seed)
    out = []
    for p in perceived:
        q = dict(p)
        for k in ("embeddings", "maps"):
            a = np.asarray(p[k])
            q[k] = (a * (1.0 + noise * rng.standard_normal(a.shape))).astype(a.dtype)
        out.append(q)
    return out


def _prepare(seq: str, noise: float = 0.0, seed: int = 0) -> list:
    import target as T
    from edge_app.eval.target_seq import loop_frames, read_seqinfo
    from edge_app.runtime.target_eval import default_video, perceive_sequence
    from edge_app.runtime.target_replay import _detections
    from edge_app.tracking import make_tracker
    from edge_app.types import Frame
    import numpy as np

    info = read_seqinfo(T.SEQS[seq][0])
    cfg = T._cfg({})
    video = T.SEQS[seq][1] or default_video(T.SEQS[seq][0])
    perceived = perceive_sequence(cfg, video, loop_frames(info.length, info.fps, cfg.runtime.rate_hz),
                                  CHECKOUT / ".cache" / "target-eval")
    if noise:
        perceived = _perturb(perceived, noise, seed)
    tracker = make_tracker(cfg.tracking)
    import cv2
    cap = cv2.VideoCapture(str(video)) if getattr(tracker, "reads_image", False) else None
    k, per = -1, {}
    for p in perceived:
        bgr = np.zeros(tuple(p["shape"]), np.uint8)
        while cap is not None and k < p["frame"]:
            ok, bgr = cap.read()
            k += 1
        per[p["frame"]] = tracker.update(_detections(p), Frame(index=p["frame"], t=p["frame"] / info.fps, bgr=bgr))
    _TRACKS[seq] = (perceived, per)
    return perceived


def _one(job) -> dict:
    import target as T
    import edge_app.tracking as tracking
    from edge_app.runtime.target_eval import eval_target_seq

    name, seq, pid = job
    perceived, per = _TRACKS[seq]
    tracking.make_tracker = lambda settings, *a, **k: _Replayed(per)   # noqa: E731 (replay_identity imports it)
    cfg = T._cfg({c[0]: c[2] for c in T.CONFIGS}[name])
    if getattr(cfg.reid.target, "birth_hint", False):   # the shared tracks are the tracker's without a target
        from dataclasses import replace

        cfg = replace(cfg, reid=replace(cfg.reid, target=replace(cfg.reid.target, birth_hint=False)))
    video = T.SEQS[seq][1] or T.SEQS[seq][0] / "unused.mp4"   # read by no one (the tracks are given)
    fig = eval_target_seq(str(T.SEQS[seq][0]), cfg, str(video), ids=[pid], perceived=perceived)
    p = fig["per_identity"][0]
    return {"seq": seq, "id": pid, "wrong": p["wrong_reidentifications"], "correct": p["correct_reidentifications"],
            "reid_success": p["reid_success_rate"], "false_target_frames": p["false_target_frames"],
            "reids": [[r["frame"], r.get("picked")] for r in p["reidentifications"]]}


def main() -> int:
    import subprocess

    import target as T

    ap = argparse.ArgumentParser()
    ap.add_argument("name")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seqs", nargs="+", default=["PETS09-S2L1"])
    ap.add_argument("--json")
    ap.add_argument("--noise", type=float, default=0.0, help="relative noise on descriptors and maps (_perturb)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    t0 = time.time()
    for seq in a.seqs:
        _prepare(seq, a.noise, a.seed)
    jobs = [(a.name, s, pid) for s in a.seqs for pid in T.eligible(s)]
    with ProcessPoolExecutor(a.jobs, mp_context=mp.get_context("fork")) as ex:
        rows = list(ex.map(_one, jobs))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    out = {"commit": commit, "name": a.name, "noise": a.noise, "seed": a.seed, "wrong": sum(r["wrong"] for r in rows),
           "correct": sum(r["correct"] for r in rows), "wall_s": round(time.time() - t0),
           "load": os.getloadavg()[0], "per_identity": rows}
    print(f"{commit} {a.name} noise {a.noise} seed {a.seed}: {out['wrong']} wrong / {out['correct']} correct ({out['wall_s']} s)")
    for r in rows:
        print(f"  {r['seq']} gt {r['id']}: {r['wrong']} / {r['correct']} {r['reids']}")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
