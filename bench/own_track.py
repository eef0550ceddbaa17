"""The target's own-track consistency (reid.own_track) and the link's margin (reid.target.link_margin).

    python bench/own_track.py --motion          # motion-only replay, nine MOT15 sequences (fast)
    python bench/own_track.py --full --jobs 2   # the full pipeline (model) on PETS09-S2L1 and TUD-Campus
    python bench/own_track.py --rematches       # every track's re-matches after a gap (the ratio's choice)
    python bench/own_track.py --figure          # PETS09 gt 15's crops and descriptor figures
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


RATIOS = (1.0, 0.75, 0.5)


def _seq_cfg(seq: str, over: dict):
    """The demo profile with ``over`` (reid.target), as bench/target_motion runs ``seq``: on det.txt no
    descriptors (calibration off) and MOT's boxes already (no box convention)."""
    import bench.target_motion as tm
    from dataclasses import replace

    # the tracks are computed once per sequence and shared, so without the target's birth hint (reid.birth_hint),
    # which would make them depend on the target: this bench's figures are those of the tracker without it
    cfg = tm._cfg({"birth_hint": False, **over})
    if seq in tm.VIDEO_SEQS:
        return cfg
    return replace(cfg, reid=replace(cfg.reid, target=replace(cfg.reid.target, calibration=False)),
                   tracking=replace(cfg.tracking, box_centre="box", box_width_scale=1.0))


def _tracked(seq: str) -> tuple:
    """``(tracked, gt of the loop frames)`` of one sequence, as bench/target_motion replays it."""
    import bench.target_motion as tm
    from edge_app.eval.target_seq import read_seqinfo, read_visible_gt

    cfg = _seq_cfg(seq, {})
    info = read_seqinfo(tm.DATA / seq)
    perceived = tm.perceived_video(seq, cfg) if seq in tm.VIDEO_SEQS else tm.perceived_det(seq, cfg)
    loop = {p["frame"] + 1 for p in perceived}
    gt = {f: v for f, v in read_visible_gt(tm.DATA / seq).items() if f in loop}
    return list(tm.track_all(perceived, cfg, info.fps, tm.VIDEO_SEQS.get(seq))), gt


def rematches() -> dict:
    """Every re-match of every track after at least one missed loop frame, on all nine sequences:
    the gt person before (its last matched frame) and after, and whether another track unmatched
    then (seen within the tracker's max age) is predicted nearer than ratio x the track's own
    prediction (the guard's rule, for every track rather than only the targets')."""
    import collections

    import bench.target_motion as tm
    from edge_app.eval.target_seq import match_boxes
    from edge_app.reid.evidence import _gate_distance, _ground
    from edge_app.runtime.reid_workers import track_lifetime_s

    counts = {r: collections.Counter() for r in RATIOS}
    for seq in list(tm.VIDEO_SEQS) + tm.DET_SEQS:
        tracked, gt = _tracked(seq)
        cfg = _seq_cfg(seq, {})
        ts, life = cfg.reid.target, track_lifetime_s(cfg.tracking)
        seen, person, prev_t = {}, {}, None
        for frame, t, tracks, boxes, desc, shape in tracked:
            who = match_boxes({tr.id: np.asarray(tr.box, np.float64) for tr in tracks}, gt.get(frame + 1, {}))
            vis = {tr.id: tr for tr in tracks if tr.det_index is not None}
            for i, tr in vis.items():
                rec = seen.get(i)
                if rec and prev_t is not None and rec[-1][0] < prev_t - 1e-9:
                    before, after = person.get(i), who.get(i)
                    kind = "unknown" if before is None or after is None else ("same" if before == after else "switch")
                    d_own = _gate_distance(list(rec), tr, t, ts.person_height_m)
                    d_other = min((_gate_distance(list(r), tr, t, ts.person_height_m) for j, r in seen.items()
                                   if j not in vis and t - r[-1][0] <= life + 1e-9), default=np.inf)
                    for ratio in RATIOS:
                        counts[ratio][(kind, bool(d_other < ratio * d_own))] += 1
                rec = seen.setdefault(i, collections.deque(maxlen=64))
                rec.append((t,) + _ground(tr, ts.person_height_m))
                while len(rec) > 2 and t - rec[0][0] > ts.velocity_window_s + 1e-9:
                    rec.popleft()
                person[i] = who.get(i)
            prev_t = t
        print("rematches", seq, dict(counts[0.5]), flush=True)
    return {str(r): {k: {"flagged": c[(k, True)], "of": c[(k, True)] + c[(k, False)]}
                     for k in ("same", "switch", "unknown")} for r, c in counts.items()}


def motion(min_frames: int) -> list:
    import bench.target_motion as tm
    from edge_app.eval.target_seq import identities, summarise

    rows, tracked_of = [], {}
    for name, what, over in CONFIGS:
        row = {"name": name, "what": what, "sequences": {}}
        for seq in list(tm.VIDEO_SEQS) + tm.DET_SEQS:
            if seq not in tracked_of:   # the tracks do not depend on the target settings
                tracked_of[seq] = _tracked(seq)
            tracked, gt = tracked_of[seq]
            cfg = _seq_cfg(seq, over)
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


def full(jobs: int, names: list, out: dict, save) -> dict:
    """``out`` (config -> sequence -> figures) with ``names``' runs added; ``save(out)`` after each one."""
    import bench.target as bt

    work = [(n, s, pid, {"target": over}) for n, _, over in CONFIGS if n in names
            for s in bt.SEQS for pid in bt.eligible(s)]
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
                save(out)
                print(name, seq, {k: merged.get(k) for k in bt.KEYS}, flush=True)
    return out


GT15 = {"before the hide (every sighting the target layer had)": (15, [50, 60, 70, 80, 92]),
        "gt 19 at 108 (the detection the tracker gave gt 15's track)": (19, [108]),
        "after (its new track, from 150)": (15, [150, 165, 185, 205])}


def gt15_figure(path: Path) -> dict:
    """PETS09-S2L1 gt 15: its gt crops before the hide, gt 19 passing behind the same sign, gt 15
    after; and the centred cosine of its descriptors (our detector's, matched to gt) before vs after."""
    import cv2

    import bench.target as bt
    from edge_app.eval.target_seq import loop_frames, match_boxes, read_seqinfo, read_visible_gt
    from edge_app.runtime.target_eval import perceive_sequence

    gt = read_visible_gt(bt.SEQS["PETS09-S2L1"][0])
    want = {f: (gid, label) for label, (gid, fs) in GT15.items() for f in fs}
    cap, k, tiles = cv2.VideoCapture(str(bt.VTEST)), 0, []
    while k < max(want):
        ok, im = cap.read()
        k += 1
        if ok and k in want:
            gid, label = want[k]
            b = np.round(gt[k][gid]).astype(int)
            c = cv2.resize(im[max(b[1] - 10, 0):b[3] + 10, max(b[0] - 10, 0):b[2] + 10], (80, 200))
            cv2.putText(c, f"{k} g{gid}", (2, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 255, 255), 1)
            tiles.append(c)
    cap.release()
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.concatenate(tiles, 1), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    cfg = bt._cfg({})
    info = read_seqinfo(bt.SEQS["PETS09-S2L1"][0])
    per = perceive_sequence(cfg, bt.VTEST, loop_frames(info.length, info.fps, cfg.runtime.rate_hz))
    desc: dict = {}
    for p in per:
        m = match_boxes({i: np.asarray(b, np.float64) for i, b in enumerate(p["boxes"])}, gt.get(p["frame"] + 1, {}))
        for i, gid in m.items():
            desc.setdefault(gid, []).append((p["frame"] + 1, p["embeddings"][i]))
    seen = np.array([d for v in desc.values() for f, d in v if f <= 92])   # everyone seen until the hide
    mu = seen.mean(axis=0)
    unit = lambda x: (x - mu) / np.linalg.norm(x - mu, axis=-1, keepdims=True)  # noqa: E731
    early = unit(np.array([d for f, d in desc[15] if f <= 92]))
    late = unit(np.array([d for f, d in desc[15] if f >= 150]))
    g19 = unit(np.array([d for f, d in desc[19] if f <= 92]))
    return {"early_n": len(early), "late_n": len(late), "early_early": float((early @ early.T).mean()),
            "late_late": float((late @ late.T).mean()), "early_late": float((early @ late.T).mean()),
            "late_best_early": float((early @ late.T).max(axis=0).mean()),
            "late_best_gt19": float((g19 @ late.T).max(axis=0).mean())}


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
    if "rematches" in doc:
        lines += ["## Re-matches after a missed frame, every track, nine sequences (the ratio's choice)", "",
                  "Each re-match of a track after at least one missed loop frame, judged by gt: the same person "
                  "before and after, another person (a switch), or one side matching no gt at IoU 0.5; flagged: "
                  "another unmatched track predicted nearer than ratio x the track's own prediction.", "",
                  "| ratio | same person flagged | switches flagged | unknown flagged |", "|---|---|---|---|"]
        for r, c in doc["rematches"].items():
            lines.append(f"| {r} | {c['same']['flagged']} of {c['same']['of']} | {c['switch']['flagged']} of "
                         f"{c['switch']['of']} | {c['unknown']['flagged']} of {c['unknown']['of']} |")
        lines.append("")
    if "gt15" in doc:
        g = doc["gt15"]
        lines += ["## PETS09-S2L1 gt 15's descriptors (own_track_gt15.png: the crops)", "",
                  f"Centred cosine (mean of everyone seen until frame 92 removed) of our detector's descriptors "
                  f"matched to gt: gt 15 before the hide ({g['early_n']} loop frames up to 92) with itself "
                  f"{g['early_early']:.3f}; after (frames >= 150, {g['late_n']}) with itself {g['late_late']:.3f}; "
                  f"before vs after {g['early_late']:.3f} (each late one's best early match, mean "
                  f"{g['late_best_early']:.3f}; its best match in gt 19's before-frames {g['late_best_gt19']:.3f}).", ""]
    notes = RESULTS / "own_track-notes.md"
    path.write_text("\n".join(lines) + ("\n" + notes.read_text() if notes.is_file() else ""))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--motion", action="store_true")
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--report", action="store_true")
    ap.add_argument("--rematches", action="store_true", help="every track's re-matches after a gap, by ratio")
    ap.add_argument("--figure", action="store_true", help="gt 15's crops (own_track_gt15.png) and descriptor figures")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", nargs="+", help="--full: configuration names")
    ap.add_argument("--min-frames", type=int, default=10, help="motion: visible loop frames an identity needs")
    ap.add_argument("--out", default=str(RESULTS))
    a = ap.parse_args()
    out = Path(a.out)
    path = out / "own_track.json"
    doc = json.loads(path.read_text()) if path.is_file() else {}
    if a.motion:
        doc["motion"] = motion(a.min_frames)
    if a.full:
        def save(figs):
            doc["full"] = figs
            path.write_text(json.dumps(doc, indent=1, default=float) + "\n")
        full(a.jobs, a.only or [c[0] for c in CONFIGS], doc.get("full", {}), save)
    if a.figure:
        doc["gt15"] = gt15_figure(out / "own_track_gt15.png")
    if a.rematches:
        doc["rematches"] = rematches()
    if a.motion or a.full or a.figure or a.rematches:
        path.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    write_md(out / "own_track.md", doc)
    print((out / "own_track.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
