"""Benchmark scenes (not a test): the whole pipeline on composited ETH/UCY scenes, per tracker.

    .venv/bin/python bench/scenes.py [--scenes eth hotel zara01] [--cameras still following]
        [--trackers sort bytetrack depth_sort appearance] [--seed 0] [--work DIR]

For each scene x camera, ``make_scene`` renders the scene (sprite bank built on first use,
cached under export.cache_dir), then ``eval_scene`` runs the real pipeline (detector,
tracker, groups, OCBP target re-ID, at the 5 Hz main-loop rate) once per tracker and scores
it. Writes bench/results/scenes.{json,md} and one annotated frame per scene in
bench/results/scenes/ (ground truth green, the depth_sort run's tracks blue, its target red,
the true target yellow, groups orange).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from edge_app.config import load_config  # noqa: E402
from edge_app.eval import scenes as sc  # noqa: E402
from edge_app.runtime.pipeline import run_pipeline  # noqa: E402
from edge_app.eval.sprites import load_or_build_bank  # noqa: E402
from edge_app.tracking.mot_io import read_mot  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
RESULTS = ROOT / "bench" / "results"
TARGET_GOAL = 0.97        # issue 7: target success rate with depth_sort + OCBP
GROUP_GAP_GOAL = 0.10     # issue 7: group F1 within 10 points of the exact-box score
FRAME_SCALE = 0.5         # annotated frames are stored at half size


def annotate(scene_dir: Path, run_dir: Path, out_png: Path, cfg) -> int:
    """Draw the frame where the target is hidden soonest after the first crossing (or the middle)."""
    from edge_app.sources import open_source

    info = sc.read_scene_json(str(scene_dir))
    target = sc.read_gt_target(str(scene_dir))
    n = info["window"]["frames"]
    hidden = [f for f in sorted(target) if target[f] is None and f > 1]
    want = (hidden[0] - 2) if hidden else n // 2    # just before the first disappearance
    want = max(want, 1)
    gt = read_mot(str(scene_dir / sc.GT_PERSONS))
    rec = sc.read_frames_jsonl(str(run_dir / "frames.jsonl")).get(want - 1, {})
    src = open_source(str(scene_dir / sc.RECORDING), cfg.source)
    img = None
    while (f := src.read()) is not None:
        if f.index == want - 1:
            img = f.bgr.copy()
            break
    src.close()
    if img is None:
        return want
    for r in gt.rows_of(want):
        x, y, w, h = gt.tlwh[r]
        cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), (0, 200, 0), 1)
    tid = (rec.get("target") or {}).get("id")
    for p in rec.get("persons", []):
        if p.get("id") is None:
            continue
        b = [int(v) for v in p["box"]]
        colour = (0, 0, 255) if p["id"] == tid else (255, 128, 0)
        cv2.rectangle(img, tuple(b[:2]), tuple(b[2:]), colour, 3 if p["id"] == tid else 2)
        cv2.putText(img, str(p["id"]), (b[0] + 2, b[1] + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 2)
    for g in rec.get("groups", []):
        b = [int(v) for v in g["box"]]
        cv2.rectangle(img, (b[0] - 3, b[1] - 3), (b[2] + 3, b[3] + 3), (0, 165, 255), 2)
    if target.get(want) is not None:
        b = target[want].astype(int)
        cv2.rectangle(img, (b[0] - 1, b[1] - 1), (b[2] + 1, b[3] + 1), (0, 255, 255), 1)
    cv2.putText(img, f"{info['scene']} {info['camera']} frame {want}", (6, 20), cv2.FONT_HERSHEY_SIMPLEX,
                0.6, (255, 255, 255), 2)
    small = cv2.resize(img, None, fx=FRAME_SCALE, fy=FRAME_SCALE, interpolation=cv2.INTER_AREA)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_png), small, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return want


def markdown(rows: list, scenes: list, meta: dict) -> str:
    lines = ["# Benchmark scenes: whole pipeline on composited ETH/UCY scenes", "",
             f"Command: `{meta['command']}`  ", f"Host: {meta['host']}; wall time {meta['wall_s']:.0f} s.", "",
             "Each scene: real trajectories (ETH/UCY `groups/`), real people (sprite bank: vtest.avi, "
             "bus.jpg, ccf), the target wearing the ccf positives, look-alikes (ccf negatives) nearest "
             "it and crossing between camera and target. Pipeline at 5 Hz, YOLO11n-pose on CPU, OCBP "
             "target re-ID; the target is selected as the person nearest the image centre at the start.",
             "", "Person MOTA / IDF1 / HOTA: motmetrics / TrackEval at IoU 0.5. grpF1: group F1 at T = 2/3 "
             "of the published groups against the ground truth; grpF1exact: REGROUP on the exact boxes. "
             "target: share of frames with the target visible where the reported target's box centre is "
             "within 50 px of the true one.", "", "```", sc.format_scene_table(rows), "```", ""]
    lines += ["## Scenes", "", "| scene | camera | frames | target id | target occlusions | hidden frames | frame |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for s in scenes:
        lines.append(f"| {s['scene']} | {s['camera']} | {s['frames']} | {s['target_id']} | "
                     f"{s['target_occlusions']} | {s['target_hidden_frames']} | ![](scenes/{s['png']}) |")
    lines += ["", "## Goals (issue 7)", ""]
    ds = [r for r in rows if r["tracker"] == "depth_sort"]
    for r in ds:
        ok_t = r["target_success_rate"] is not None and r["target_success_rate"] >= TARGET_GOAL
        gap = None if r["group_f1_23_exact"] is None else r["group_f1_23_exact"] - r["group_f1_23"]
        lines.append(f"- {r['scene']} {r['camera']}: target {r['target_success_rate']:.3f} "
                     f"({'meets' if ok_t else 'misses'} >= {TARGET_GOAL}); group F1 {r['group_f1_23']:.3f} vs "
                     f"{r['group_f1_23_exact']:.3f} exact, gap {gap:.3f} "
                     f"({'within' if gap is not None and gap <= GROUP_GAP_GOAL else 'beyond'} {GROUP_GAP_GOAL})")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["eth", "hotel", "zara01"])
    ap.add_argument("--cameras", nargs="+", default=["still", "following"])
    ap.add_argument("--trackers", nargs="+", default=["sort", "bytetrack", "depth_sort", "appearance"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", default=None, help="where scenes and runs go (default: cache_dir/scenes-bench)")
    ap.add_argument("--results", default=str(RESULTS))
    args = ap.parse_args(argv)
    cfg = load_config()
    s = sc.scenes_settings(cfg)
    work = Path(args.work or Path(cfg.export.cache_dir).expanduser() / "scenes-bench")
    results = Path(args.results)
    t_start = time.time()
    bank = load_or_build_bank(cfg, s, str(DATA / "reid" / "ccf"))
    rows, scene_rows = [], []
    for name in args.scenes:
        for camera in args.cameras:
            d = work / f"{name}-{camera}"
            t0 = time.time()
            info = sc.make_scene(str(DATA / "groups" / name), camera, args.seed, str(d), cfg, bank=bank)
            make_s = time.time() - t0
            for tracker in args.trackers:
                t0 = time.time()
                fig = sc.eval_scene(str(d), cfg, tracker=tracker, out_dir=str(d / f"run-{tracker}"),
                                   runner=run_pipeline)
                fig["wall_s"] = round(time.time() - t0, 1)
                rows.append(fig)
                print(sc.format_scene_table(fig).splitlines()[-1], f"({fig['wall_s']} s)", flush=True)
            png = f"{name}-{camera}.png"
            run = d / ("run-depth_sort" if "depth_sort" in args.trackers else f"run-{args.trackers[0]}")
            frame = annotate(d, run, results / "scenes" / png, cfg)
            scene_rows.append({"scene": name, "camera": camera, "frames": info["window"]["frames"],
                               "target_id": info["target_id"], "target_occlusions": info["target_occlusions"],
                               "target_hidden_frames": info["target_hidden_frames"], "png": png,
                               "annotated_frame": frame, "make_s": round(make_s, 1),
                               "crossers": info["crossers"], "window": info["window"]})
    meta = {"command": "python bench/scenes.py " + " ".join(sys.argv[1:] if argv is None else argv),
            "host": f"{platform.node()} {platform.machine()} {platform.processor() or ''}".strip(),
            "wall_s": time.time() - t_start, "bank_sources": bank.sources,
            "bank_identities": {k: len(v) for k, v in sorted(bank.identities.items())}}
    results.mkdir(parents=True, exist_ok=True)
    slim = [{k: v for k, v in r.items() if not isinstance(v, dict)} for r in rows]
    (results / "scenes.json").write_text(json.dumps({"meta": meta, "scenes": scene_rows, "runs": slim,
                                                     "goals": {"target_success_rate": TARGET_GOAL,
                                                               "group_f1_gap": GROUP_GAP_GOAL}},
                                                    indent=1, default=float))
    (results / "scenes.md").write_text(markdown(slim, scene_rows, meta))
    print(sc.format_scene_table(slim))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
