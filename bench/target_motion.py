"""Motion-only target protocol: the state machine's handover on its own, on every MOT15
sequence here (det.txt, no images) and on PETS09-S2L1 / TUD-Campus with our detector.

    python bench/target_motion.py                      # all sequences, the chosen settings
    python bench/target_motion.py --set handover_s=0   # a reid.target override (repeatable)

For each gt identity with at least ``--min-frames`` visible loop frames, the person is
selected at its first sighting (as ``edge-app eval target --seq``) and the state machine
(``reid.target.TargetStateMachine``) runs with the model never ready: a re-identification
here is a motion handover. On det.txt sequences there are no descriptors, so the
appearance guard (calibration) is off; on the two video sequences it is what the live
stage gets. The tracker is the demo profile's (appearance tracker; on det.txt motion-only:
without descriptors its cascade uses 1 - IoU). With the target's birth hint
(reid.target.birth_hint, on by default) the tracks depend on the target, so the tracker runs
per identity; without it they are computed once per sequence. This is the out-of-sample check of wrong handovers:
the handover settings were set on PETS09-S2L1; the seven det.txt sequences played no part.
Writes bench/results/target_motion.{json,md}.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data" / "mot15"
PROFILE = ROOT / "config" / "profiles" / "vtest-demo.yaml"
RESULTS = ROOT / "bench" / "results"
NOTES = RESULTS / "target_motion-notes.md"   # hand-written, appended to target_motion.md
VIDEO_SEQS = {"PETS09-S2L1": Path.home() / ".cache" / "edge_app" / "data" / "vtest.avi",
              "TUD-Campus": DATA / "TUD-Campus" / "TUD-Campus.mp4"}
DET_SEQS = ["ADL-Rundle-6", "ETH-Bahnhof", "ETH-Sunnyday", "KITTI-13", "KITTI-17", "TUD-Stadtmitte", "Venice-2"]


def _cfg(target_overrides: dict):
    from edge_app.config import load_config

    doc = {"reid": {"target": target_overrides}} if target_overrides else None
    return load_config(str(PROFILE), doc)


def perceived_video(seq: str, cfg) -> list:
    """Our detector's loop frames (cached by bench/target.py's perception)."""
    from edge_app.eval.target_seq import loop_frames, read_seqinfo
    from edge_app.runtime.target_eval import perceive_sequence

    info = read_seqinfo(DATA / seq)
    return perceive_sequence(cfg, VIDEO_SEQS[seq], loop_frames(info.length, info.fps, cfg.runtime.rate_hz),
                             ROOT / ".cache" / "target-eval")


def perceived_det(seq: str, cfg) -> list:
    """det.txt's rows of the loop frames, as the replay's perception (no descriptors)."""
    from edge_app.eval.target_seq import loop_frames, read_seqinfo
    from edge_app.tracking import sanitize_detections
    from edge_app.tracking.mot_io import detections_per_frame, read_mot

    info = read_seqinfo(DATA / seq)
    per = detections_per_frame(read_mot(str(DATA / seq / "det" / "det.txt")), info.length)
    out = []
    for k in loop_frames(info.length, info.fps, cfg.runtime.rate_hz):
        det, _ = sanitize_detections(per[k], cfg.tracking.min_box_px)
        out.append({"frame": k, "shape": (info.height, info.width, 3), "boxes": det.boxes,
                    "scores": det.scores, "embeddings": None})
    return out


def track_all(perceived: list, cfg, fps: float, video=None, machine=None):
    """``[(frame, t, tracks, boxes, descriptors, image shape)]``: the tracker over the loop
    frames (given the video's frames when it reads the image, as the live loop), yielded one
    at a time. ``machine``: the target's state machine, whose birth hint (reid.birth_hint)
    the tracker gets at each frame from the machine's state after the previous one."""
    from edge_app.reid.birth_hint import birth_hint
    from edge_app.runtime.perception import track_frame
    from edge_app.runtime.target_replay import _VideoImages
    from edge_app.tracking import make_tracker
    from edge_app.types import Detections, Frame

    class Hint:   # the target stage's birth_hint, as TargetReID gives it
        def birth_hint(self, t, shape):
            return birth_hint(machine, t, shape)

    tracker = make_tracker(cfg.tracking)
    images = _VideoImages(video) if video is not None and getattr(tracker, "reads_image", False) else None
    for p in perceived:
        kp = p.get("keypoints")   # the tracker's box convention (tracking.box_centre) reads them, as live
        det = Detections(np.asarray(p["boxes"], np.float32), np.asarray(p["scores"], np.float32),
                         None if kp is None else np.asarray(kp, np.float32), None, p["embeddings"], p["frame"])
        frame = Frame(index=p["frame"], t=p["frame"] / fps, bgr=None if images is None else images.get(p["frame"]))
        tracks = track_frame(tracker, det, frame, None if machine is None else Hint())
        yield p["frame"], frame.t, tracks, det.boxes, p["embeddings"], p["shape"]
    if images is not None:
        images.close()


def replay_motion(tracked, gt: dict, pid: int, cfg, live: tuple | None = None) -> tuple:
    """``(outcomes, extra)`` of one identity: the state machine with the model never ready.
    ``tracked``: the tracks shared by every identity (:func:`track_all` without a machine), or
    None with ``live`` = (perceived, fps, video): the tracker runs here with the machine's
    birth hint (target_replay.tracks_depend_on_target)."""
    from edge_app.eval.target_seq import FrameOutcome, match_boxes, selection_track
    from edge_app.reid.target import LOST, TargetStateMachine
    from edge_app.runtime.reid_workers import track_lifetime_s

    m = TargetStateMachine(cfg.reid, track_lifetime_s(cfg.tracking))
    if tracked is None:
        tracked = track_all(live[0], cfg, live[1], live[2], machine=m)
    owners, outcomes, selected, prev = {}, [], None, 0
    for frame, t, tracks, boxes, desc, shape in tracked:
        g = gt.get(frame + 1, {})
        for tid, gid in match_boxes({tr.id: np.asarray(tr.box, np.float64) for tr in tracks}, g).items():
            owners.setdefault(tid, gid)
        if selected is None:
            tid = selection_track(g, pid, tracks, owners)
            if tid is not None:
                m.select(tid, tracks)
                selected = (frame + 1, tid)
        m.step(tracks, shape, False, t=t, descriptors=desc, boxes=boxes)
        reided = m.reidentifications > prev
        prev = m.reidentifications
        vis = {tr.id for tr in tracks if tr.det_index is not None}
        outcomes.append(FrameOutcome(
            frame=frame, t=t, state=m.state, target_id=m.target_id if m.state != LOST else None, score=m.score,
            tracks={tr.id: np.asarray(tr.box, np.float64) for tr in tracks},
            detections=[np.asarray(b, np.float64) for b in boxes], reidentified=reided,
            measured=m.target_id in vis and m.target_id != m.guard.suspect, excluded=frozenset(m.excluded)))
    return outcomes, {"selected_gt_frame": None if selected is None else selected[0],
                      "rejected": dict(m.rejected), "handovers": m.handovers, "links": m.links}


_TRACKED: dict = {}


def run_sequence(seq: str, cfg, min_frames: int) -> dict:
    from edge_app.eval.target_seq import identities, read_seqinfo, read_visible_gt, score_identity, summarise
    from edge_app.runtime.target_replay import tracks_depend_on_target

    info = read_seqinfo(DATA / seq)
    video = seq in VIDEO_SEQS
    if not video:   # no descriptors: no appearance guard; det.txt boxes are MOT's convention already (no keypoints)
        cfg = replace(cfg, reid=replace(cfg.reid, target=replace(cfg.reid.target, calibration=False)),
                      tracking=replace(cfg.tracking, box_centre="box", box_width_scale=1.0))
    if seq not in _TRACKED:   # without the birth hint the tracks do not depend on the target: once per sequence
        perceived = perceived_video(seq, cfg) if video else perceived_det(seq, cfg)
        _TRACKED[seq] = (perceived, list(track_all(perceived, cfg, info.fps, VIDEO_SEQS.get(seq))))
    perceived, tracked = _TRACKED[seq]
    per_identity = tracks_depend_on_target(cfg)   # the tracker takes the target's birth hint
    gt = read_visible_gt(DATA / seq)
    loop = {p["frame"] + 1 for p in perceived}
    gt_loop = {f: v for f, v in gt.items() if f in loop}
    per_id = []
    for pid in identities(gt_loop, [], min_frames):
        outcomes, extra = replay_motion(None if per_identity else tracked, gt_loop, pid, cfg,
                                        (perceived, info.fps, VIDEO_SEQS.get(seq)))
        start = extra["selected_gt_frame"]
        fig = score_identity(pid, outcomes, gt_loop, cfg.eval.target_success_px,
                             start_frame=start if start is not None else 1)
        fig.pop("timeline", None)
        fig.update(extra)
        per_id.append(fig)
    return {"sequence": seq, "source": "our detector" if video else "det.txt", "loop_frames": len(perceived),
            "min_frames": min_frames, **summarise(per_id), "per_identity": per_id}


# (name, what, reid.target overrides): the motion levers one by one
CONFIGS = [
    ("chosen", "the defaults: gate handover (5 s from the last sighting, 1.5 m cap) and tracklet link (5 s after "
     "the tracker's max age)", {}),
    ("no-link", "gate handover only (main before the link)", {"link_s": 0.0}),
    ("no-handover", "tracklet link only", {"handover_s": 0.0}),
    ("no-motion", "neither", {"handover_s": 0.0, "link_s": 0.0}),
    ("handover-8s", "gate handover window 8 s from the last sighting (= 5 s after the tracker's max age 3 s)",
     {"handover_s": 8.0}),
    ("loose-gate", "gate capped at 2.5 m, appearance guard -0.1", {"handover_max_gate_m": 2.5, "handover_margin": -0.1}),
    ("link-10s", "tracklet link for 10 s after the tracker's max age", {"link_s": 10.0}),
    ("link-1.5mps", "tracklet link reach grown at 1.5 m/s (not max_speed_mps 2)", {"max_speed_mps": 1.5}),
    ("link-frames-1", "handover_frames 1 (gate and link)", {"handover_frames": 1}),
    ("handover-3s", "gate handover window 3 s (not 5)", {"handover_s": 3.0}),
    ("no-clearance", "any excluded track in the gate blocks a gate handover",
     {"handover_clearance_m": 100.0, "handover_close_margin": 2.0}),
    ("no-exit-rule", "motion re-ID also after the target was last seen at the image border", {"exit_margin": 0.0}),
    ("exit-all-edges", "the exit rule counts the image's top and bottom for every box (before lane 15k)",
     {"exit_tall_fraction": 1.0}),
    ("no-occluder", "a new track much larger than the target's last box may be handed the target",
     {"occluder_ratio": 0.0}),
    ("no-gate-cap", "the gate grows without its 1.5 m cap", {"handover_max_gate_m": 100.0}),
    ("gate-1.5mps", "gate growing at 1.5 m/s (not 1)", {"handover_speed_error_mps": 1.5}),
    ("no-heading", "no heading check on the gate handover", {"handover_heading_error_mps": 100.0}),
    ("no-overrule", "a new track's appearance never overrules the tracker (a birth while the tracker kept the "
     "target's track waits for its max age; link: neither candidate nor blocker) nor a hidden competitor",
     {"appearance_overrule": False}),
    ("grace-0.4", "lost after 0.4 s of missed detections (not 1.0)", {"lost_after_s": 0.4}),
    ("min-sightings-1", "motion re-ID also of a target seen in one frame only", {"motion_min_sightings": 1}),
]


def table(results: list) -> str:
    seqs = list(dict.fromkeys(r["sequence"] for _, _, rows in results for r in rows))
    lines = ["| config | " + " | ".join(seqs) + " | total wrong / correct | flickers / lost spells |",
             "|---|" + "---|" * (len(seqs) + 2)]
    f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
    for name, _, rows in results:
        by = {r["sequence"]: r for r in rows}
        cells = [f"{f(by[s]['mean_reid_success_rate'])} ({by[s]['wrong_reidentifications']} / "
                 f"{by[s]['correct_reidentifications']})" if s in by else "-" for s in seqs]
        w = sum(r["wrong_reidentifications"] for r in rows)
        c = sum(r["correct_reidentifications"] for r in rows)
        fl = sum(r.get("flickers", 0) for r in rows)
        sp = sum(r.get("lost_spells", 0) for r in rows)
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {w} / {c} | {fl} / {sp} |")
    return "\n".join(lines)


def write_md(path: Path, results: list, min_frames: int) -> None:
    ids = {r["sequence"]: r["identities"] for _, _, rows in results[:1] for r in rows}
    what = "\n".join(f"- `{n}`: {w}" for n, w, _ in results)
    path.write_text(
        "# Motion re-identification alone, on every MOT15 sequence here (bench/target_motion.py)\n\n"
        "Cells: mean reid_success (wrong / correct re-identifications) over the identities with at least "
        f"{min_frames} visible loop frames (5 Hz): " + ", ".join(f"{s} {n}" for s, n in ids.items()) + ". "
        "The model is never ready: every re-identification is a gate handover or a tracklet link. "
        "PETS09-S2L1 and TUD-Campus: our detector (the demo profile, cached perception) with descriptors "
        "(the appearance guard on); the others: the shipped det.txt, no images, so motion only (calibration "
        "off) and the demo tracker without descriptors (its cascade on 1 - IoU). ETH-*, KITTI-* are filmed "
        "from a moving platform: image-plane motion there is not the walkers' own. The motion settings were "
        "set on PETS09-S2L1 (in-sample); the det.txt sequences played no part in choosing them. Without "
        "descriptors the appearance overrule (`appearance_overrule`) never applies: on det.txt the tracker's "
        "refusal and a hidden competitor always block. Last column: spells of state `lost` after a target, and "
        "of them those that end with a target again within 1 s (the flicker), over all sequences.\n\n"
        + what + "\n\n" + table(results) + "\n" + (("\n" + NOTES.read_text()) if NOTES.is_file() else ""))


KEEP = ("id", "visible_frames", "detected_frames", "reid_success_rate", "wrong_reidentifications",
        "correct_reidentifications", "reidentifications", "losses", "lost_spells", "flickers", "handovers", "links")


def _slim(row: dict, per_identity: bool) -> dict:
    """A sequence's figures; per identity (``KEEP``) only where asked (the json stays small),
    else just the re-identifications."""
    ids = [{k: p[k] for k in KEEP if k in p} if per_identity else {"id": p["id"], "reidentifications":
           p["reidentifications"]} for p in row["per_identity"]]
    return {**row, "per_identity": [p for p in ids if per_identity or p["reidentifications"]]}


def _value(v: str):
    try:
        return json.loads(v)
    except json.JSONDecodeError:
        return v


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seqs", nargs="+", default=list(VIDEO_SEQS) + DET_SEQS)
    ap.add_argument("--set", action="append", default=[], help="reid.target KEY=VALUE (repeatable)")
    ap.add_argument("--min-frames", type=int, default=10, help="visible loop frames an identity needs (10 = 2 s)")
    ap.add_argument("--name", default="chosen")
    ap.add_argument("--out", default=None, help="write <out>.json / .md (default: print only)")
    ap.add_argument("-v", action="store_true", help="every re-identification")
    ap.add_argument("--ablation", action="store_true", help="every configuration of CONFIGS; writes "
                    "bench/results/target_motion.md")
    a = ap.parse_args()
    if a.ablation:
        results = []
        for name, what, over in CONFIGS:
            cfg = _cfg(over)
            rows = [run_sequence(seq, cfg, a.min_frames) for seq in a.seqs]
            for r in rows:
                for p in r["per_identity"]:
                    p.pop("timeline", None)
            results.append((name, what, rows))
            print(table(results[-1:]).splitlines()[-1], flush=True)
        (RESULTS / "target_motion.json").write_text(json.dumps(
            [{"name": n, "what": w, "rows": [_slim(r, n == "chosen") for r in rows]} for n, w, rows in results],
            indent=1, default=float) + "\n")
        write_md(RESULTS / "target_motion.md", results, a.min_frames)
        print(table(results))
        return 0
    over = {k: _value(v) for k, v in (s.split("=", 1) for s in a.set)}
    cfg = _cfg(over)
    rows = []
    for seq in a.seqs:
        r = run_sequence(seq, cfg, a.min_frames)
        rows.append(r)
        f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
        print(f"{seq:15s} ids {r['identities']:3d} reid_success {f(r['mean_reid_success_rate'])} "
              f"wrong {r['wrong_reidentifications']} correct {r['correct_reidentifications']} "
              f"losses {r['losses']}", flush=True)
        if a.v:
            for p in r["per_identity"]:
                for x in p["reidentifications"]:
                    print(f"   gt {p['id']}: frame {x['frame']} -> gt {x['picked']} {'ok' if x['correct'] else 'WRONG'}")
    tot_w = sum(r["wrong_reidentifications"] for r in rows)
    tot_c = sum(r["correct_reidentifications"] for r in rows)
    print(f"TOTAL wrong {tot_w} correct {tot_c}")
    if a.out:
        out = Path(a.out)
        out.with_suffix(".json").write_text(json.dumps({"name": a.name, "overrides": over, "rows": rows},
                                                       indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
