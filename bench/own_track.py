"""The target's own-track consistency (reid.own_track) and the link's margin (reid.target.link_margin).

    python bench/own_track.py --motion          # motion-only replay, nine MOT15 sequences (fast)
    python bench/own_track.py --full --jobs 2   # the full pipeline (model) on PETS09-S2L1 and TUD-Campus
    python bench/own_track.py --report          # own_track.md from the json parts written so far

Motion: the state machine with the model never ready on every identity of the nine sequences
(bench/target_motion.py's replay, tracks computed once per sequence), per configuration:
mean reid_success, wrong / correct re-identifications, and the own-track figures the
protocol does not count: loop frames where the target is reported *measured* on a track that
matches another gt person ("stranger frames") or nobody, and every jump the guard flagged,
judged against gt (the track on another person after the jump: a switch caught; on the target:
a false alarm). Full: bench/target.py's per-identity protocol for the same configurations.
The ratio 0.5 and link_margin 0.1 were chosen on re-matches pooled over all nine sequences'
tracks and PETS09's gt 15 (in-sample for every sequence here; README / own_track-notes.md).
Writes bench/results/own_track.{json,md}.
"""
from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "bench" / "results"
CONFIGS = [
    ("chosen", "the defaults (own-track check at ratio 0.5, link margin 0.1)", {}),
    ("no-own-jump", "chosen, no own-track check (own_jump_ratio 0: main before)", {"own_jump_ratio": 0.0}),
    ("link-margin-0", "chosen, a link at appearance margin 0 (handover_margin, main before)", {"link_margin": 0.0}),
    ("before", "both off (main before this lane)", {"own_jump_ratio": 0.0, "link_margin": 0.0}),
]


def replay(tracked: list, gt: dict, pid: int, cfg) -> dict:
    """One identity, motion only (as bench/target_motion.replay_motion), with the own-track figures."""
    from edge_app.eval.target_seq import FrameOutcome, match_boxes, score_identity, selection_track
    from edge_app.reid.target import LOST, TargetStateMachine
    from edge_app.runtime.reid_workers import track_lifetime_s

    from dataclasses import replace

    # the protocol selects the person (the profile's own start-up selection off, as target_replay)
    reid = replace(cfg.reid, selection=replace(cfg.reid.selection, mode="none"))
    m = TargetStateMachine(reid, track_lifetime_s(cfg.tracking))
    owners, outcomes, selected, prev = {}, [], None, 0
    stranger = nobody = 0
    jumps = {"switch": 0, "false_alarm": 0, "unknown": 0}
    for frame, t, tracks, boxes, desc, shape in tracked:
        g = gt.get(frame + 1, {})
        who = match_boxes({tr.id: np.asarray(tr.box, np.float64) for tr in tracks}, g)
        for tid, gid in who.items():
            owners.setdefault(tid, gid)
        if selected is None:
            tid = selection_track(g, pid, tracks, owners)
            if tid is not None:
                m.select(tid, tracks)
                selected = frame + 1
        n_jumps = m.guard.jumps
        m.step(tracks, shape, False, t=t, descriptors=desc, boxes=boxes)
        if m.guard.jumps > n_jumps:
            gid = who.get(m.guard.suspect)
            jumps["unknown" if gid is None else ("false_alarm" if gid == pid else "switch")] += 1
        vis = {tr.id for tr in tracks if tr.det_index is not None}
        measured = m.target_id in vis and m.target_id != m.guard.suspect
        if measured and m.state != LOST and selected is not None:
            gid = who.get(m.target_id)
            stranger += int(gid is not None and gid != pid)
            nobody += int(gid is None)
        reided = m.reidentifications > prev
        prev = m.reidentifications
        outcomes.append(FrameOutcome(
            frame=frame, t=t, state=m.state, target_id=m.target_id if m.state != LOST else None, score=m.score,
            tracks={tr.id: np.asarray(tr.box, np.float64) for tr in tracks},
            detections=[np.asarray(b, np.float64) for b in boxes], reidentified=reided,
            measured=measured, excluded=frozenset(m.excluded)))
    fig = score_identity(pid, outcomes, gt, cfg.eval.target_success_px, start_frame=selected or 1)
    fig.pop("timeline", None)
    fig.update(stranger_frames=stranger, nobody_frames=nobody, jumps=jumps)
    return fig


def motion(min_frames: int) -> list:
    import bench.target_motion as tm
    from dataclasses import replace

    from edge_app.eval.target_seq import identities, read_seqinfo, read_visible_gt, summarise

    rows = []
    tracked_of = {}
    for name, what, over in CONFIGS:
        row = {"name": name, "what": what, "sequences": {}}
        for seq in list(tm.VIDEO_SEQS) + tm.DET_SEQS:
            cfg = tm._cfg(over)
            info = read_seqinfo(tm.DATA / seq)
            video = seq in tm.VIDEO_SEQS
            if not video:
                cfg = replace(cfg, reid=replace(cfg.reid, target=replace(cfg.reid.target, calibration=False)),
                              tracking=replace(cfg.tracking, box_centre="box", box_width_scale=1.0))
            if seq not in tracked_of:
                perceived = tm.perceived_video(seq, cfg) if video else tm.perceived_det(seq, cfg)
                tracked_of[seq] = (perceived, tm.track_all(perceived, cfg, info.fps, tm.VIDEO_SEQS.get(seq)))
            perceived, tracked = tracked_of[seq]
            loop = {p["frame"] + 1 for p in perceived}
            gt = {f: v for f, v in read_visible_gt(tm.DATA / seq).items() if f in loop}
            per = [replay(tracked, gt, pid, cfg) for pid in identities(gt, [], min_frames)]
            s = summarise(per)
            row["sequences"][seq] = {
                "mean_reid_success_rate": s["mean_reid_success_rate"],
                "wrong": s["wrong_reidentifications"], "correct": s["correct_reidentifications"],
                "stranger_frames": sum(p["stranger_frames"] for p in per),
                "nobody_frames": sum(p["nobody_frames"] for p in per),
                "jumps": {k: sum(p["jumps"][k] for p in per) for k in ("switch", "false_alarm", "unknown")},
                "per_identity": {p["id"]: {"reid_success": p["reid_success_rate"],
                                           "stranger": p["stranger_frames"], "jumps": p["jumps"]}
                                 for p in per if p["stranger_frames"] or any(p["jumps"].values())}}
            print(name, seq, {k: v for k, v in row["sequences"][seq].items() if k != "per_identity"}, flush=True)
        rows.append(row)
    return rows


def full(jobs: int) -> dict:
    import bench.target as bt

    out: dict = {}
    work = [(n, s, pid, {"target": over}) for n, _, over in CONFIGS for s in bt.SEQS for pid in bt.eligible(s)]
    for seq in bt.SEQS:   # perception once per sequence (cached)
        from edge_app.eval.target_seq import loop_frames, read_seqinfo
        from edge_app.runtime.target_eval import default_video, perceive_sequence

        info = read_seqinfo(bt.SEQS[seq][0])
        cfg = bt._cfg({})
        perceive_sequence(cfg, bt.SEQS[seq][1] or default_video(bt.SEQS[seq][0]),
                          loop_frames(info.length, info.fps, cfg.runtime.rate_hz))
    parts: dict = {}
    with ProcessPoolExecutor(jobs) as ex:
        for fut in as_completed([ex.submit(bt.run_one, w) for w in work]):
            name, seq, fig, p = fut.result()
            p.pop("evidence", None)
            p.pop("timeline", None)
            parts.setdefault((name, seq), []).append((fig, p))
            if len(parts[(name, seq)]) == len(bt.eligible(seq)):
                merged = bt.merge(parts[(name, seq)])
                out.setdefault(name, {})[seq] = merged
                print(name, seq, {k: merged.get(k) for k in bt.KEYS}, flush=True)
    return out


def write_md(path: Path, doc: dict) -> None:
    f = lambda v: "-" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))  # noqa: E731
    lines = ["# The target's own-track consistency (bench/own_track.py)", ""]
    lines += [f"- `{n}`: {w}" for n, w, _ in CONFIGS] + [""]
    if "motion" in doc:
        seqs = list(doc["motion"][0]["sequences"])
        lines += ["## Motion only (model never ready), nine MOT15 sequences", "",
                  "Cells: mean reid_success (wrong / correct re-IDs) [stranger frames: the target reported measured "
                  "on another gt person's track]. Last columns: over all nine, and the jumps the guard flagged "
                  "(switch caught / false alarm / track on nobody).", "",
                  "| config | " + " | ".join(seqs) + " | wrong / correct | stranger frames | jumps |",
                  "|---|" + "---|" * (len(seqs) + 3)]
        for r in doc["motion"]:
            cells = [f"{f(c['mean_reid_success_rate'])} ({c['wrong']} / {c['correct']}) [{c['stranger_frames']}]"
                     for c in r["sequences"].values()]
            tw = sum(c["wrong"] for c in r["sequences"].values())
            tc = sum(c["correct"] for c in r["sequences"].values())
            ts = sum(c["stranger_frames"] for c in r["sequences"].values())
            j = {k: sum(c["jumps"][k] for c in r["sequences"].values()) for k in ("switch", "false_alarm", "unknown")}
            lines.append(f"| {r['name']} | " + " | ".join(cells)
                         + f" | {tw} / {tc} | {ts} | {j['switch']} / {j['false_alarm']} / {j['unknown']} |")
        lines.append("")
    if "full" in doc:
        lines += ["## Full pipeline (model), PETS09-S2L1 and TUD-Campus (bench/target.py's protocol)", "",
                  "| config | sequence | mean success | mean reid_success | wrong | correct | false-target frames | "
                  "median re-acq. (s) | min reid_success (>=100 frames) | gt 15 reid_success |", "|" + "---|" * 10]
        for n, _, _ in CONFIGS:
            for seq, r in doc["full"].get(n, {}).items():
                g15 = next((p["reid_success_rate"] for p in r["per_identity"] if p["id"] == 15), None)
                lines.append(f"| {n} | {seq} | {f(r['mean_success_rate'])} | {f(r['mean_reid_success_rate'])} | "
                             f"{r['wrong_reidentifications']} | {r['correct_reidentifications']} | "
                             f"{r['false_target_frames']} | {f(r['median_reacquire_s'])} | "
                             f"{f(r['min_reid_success_rate_100'])} | {f(g15) if seq == 'PETS09-S2L1' else '-'} |")
        lines.append("")
    notes = RESULTS / "own_track-notes.md"
    path.write_text("\n".join(lines) + ("\n" + notes.read_text() if notes.is_file() else ""))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--motion", action="store_true")
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--report", action="store_true")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--min-frames", type=int, default=10, help="motion: visible loop frames an identity needs")
    ap.add_argument("--out", default=str(RESULTS))
    a = ap.parse_args()
    out = Path(a.out)
    path = out / "own_track.json"
    doc = json.loads(path.read_text()) if path.is_file() else {}
    if a.motion:
        doc["motion"] = motion(a.min_frames)
    if a.full:
        doc["full"] = full(a.jobs)
    if a.motion or a.full:
        path.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    write_md(out / "own_track.md", doc)
    print((out / "own_track.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
