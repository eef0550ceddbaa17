"""One identity's target replay, frame by frame: where the seconds of a re-acquisition go.

    python bench/target_frames.py PETS09-S2L1 11 --frames 215 265
    python bench/target_frames.py PETS09-S2L1 12 --frames 240 302 --set clear_candidate=false

Per loop frame in the gt-frame range: whether the person is visible in the gt and detected
(the score of the detection that matches its gt box, IoU >= 0.5), the tracker's own records
on the person (id, C confirmed / T tentative, hits, frames since the last match: a tentative
track is not reported yet), the reported tracks on the person, the target state and id,
the score ledger of the person's reported tracks (scored frames, frames above delta_reid),
every candidate the model scored this frame (track, score, calibration margin, plausible,
the gt person it first matched) and the rejections counted this frame. The replay is
bench/target.py's (edge_app.runtime.target_replay, the live target stage without threads,
the cached perception); ``--set`` overrides reid.target keys. Prints only; writes nothing.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _value(v: str):
    import yaml

    return yaml.safe_load(v)


def main() -> int:
    from bench.target import SEQS, _cfg
    from edge_app.eval.target_seq import loop_frames, match_boxes, read_seqinfo, read_visible_gt, selection_track
    from edge_app.runtime.perception import track_frame
    from edge_app.runtime.reid_workers import TargetReID
    from edge_app.runtime.target_eval import default_video, perceive_sequence
    from edge_app.runtime.target_replay import _detections, _VideoImages
    from edge_app.tracking import make_tracker
    from edge_app.types import Frame

    ap = argparse.ArgumentParser()
    ap.add_argument("seq", choices=list(SEQS))
    ap.add_argument("id", type=int, help="gt person")
    ap.add_argument("--frames", type=int, nargs=2, default=[1, 10 ** 6], help="gt frame range to print")
    ap.add_argument("--set", action="append", default=[], help="reid.target KEY=VALUE (repeatable)")
    a = ap.parse_args()
    target = {k: _value(v) for k, v in (s.split("=", 1) for s in a.set)}
    seq_dir, video = SEQS[a.seq]
    video = video or default_video(seq_dir)
    cfg = _cfg({"target": target} if target else {})
    cfg = replace(cfg, reid=replace(cfg.reid, selection=replace(cfg.reid.selection, mode="none")))
    info, gt = read_seqinfo(seq_dir), read_visible_gt(seq_dir)
    perceived = perceive_sequence(_cfg({}), video, loop_frames(info.length, info.fps, cfg.runtime.rate_hz),
                                  ROOT / ".cache" / "target-eval")
    tracker = make_tracker(cfg.tracking)
    images = _VideoImages(video) if getattr(tracker, "reads_image", False) else None
    reid = TargetReID(cfg, embedder=None, start=False)
    selected, owners, before = None, {}, {}
    for p in perceived:
        bgr = images.get(p["frame"]) if images is not None else np.zeros(tuple(p["shape"]), np.uint8)
        frame = Frame(index=p["frame"], t=p["frame"] / info.fps, bgr=bgr)
        tracks = track_frame(tracker, _detections(p), frame, reid)   # with the target's birth hint, as live
        g = gt.get(p["frame"] + 1, {})
        matched = match_boxes({t.id: np.asarray(t.box, np.float64) for t in tracks}, g)
        for tid, gid in matched.items():
            owners.setdefault(tid, gid)
        if selected is None and (tid := selection_track(g, a.id, tracks, owners)) is not None:
            reid._last_tracks = list(tracks)
            reid.select(tid)
            selected = tid
        m = reid.machine
        n_log = len(m.log)
        state = reid.update(frame, tracks, feature_maps=p["maps"], descriptors=p["embeddings"], boxes=p["boxes"])
        scored = list(m.log)[n_log:]
        reid.run_workers_once()
        gf = p["frame"] + 1
        rejected = {k: v - before.get(k, 0) for k, v in m.rejected.items() if v != before.get(k, 0)}
        before = dict(m.rejected)
        if not a.frames[0] <= gf <= a.frames[1]:
            continue
        truth = g.get(a.id)
        dets = match_boxes(dict(enumerate(np.asarray(b, np.float64) for b in p["boxes"])), {a.id: truth}) if truth is not None else {}
        det = next((round(float(p["scores"][k]), 2) for k, v in dets.items() if v == a.id), None)
        recs = tracker._store.records   # the tracker's book-keeping, tentative tracks included (diagnostics)
        boxes = tracker._boxes(tracker._store.mean) if len(recs) else np.zeros((0, 4))
        on = match_boxes(dict(enumerate(boxes)), {a.id: truth}) if truth is not None else {}
        rec = [f"{recs[i].id}{'C' if recs[i].confirmed else 'T'}h{recs[i].hits}u{recs[i].time_since_update}"
               for i, v in on.items() if v == a.id]
        own = [tid for tid, gid in matched.items() if gid == a.id]
        print(f"{gf:4d} t {frame.t:6.2f} visible {int(truth is not None)} det {det} records {rec} reported {own} "
              f"state {state.state} target {m.target_id} ledger {({i: m.ledger.counts(i) for i in own})} "
              f"scored {[(i, round(s, 3), None if mg is None else round(mg, 2), pl, owners.get(i)) for _, i, s, mg, pl in scored]} "
              f"rejected {rejected}")
    if images is not None:
        images.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
