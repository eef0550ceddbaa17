"""The target decision on made scenes where a close target is lost and comes back (not a test).

    .venv/bin/python bench/scene_events.py [--events hold away] [--scenes hotel eth zara01]
        [--rows chosen before-15k] [--tracker appearance] [--work DIR] [--out NAME]

A 'following' robot 1.0 m behind the target (a camera at person height frames it from the top
of the image to its bottom in every frame), the window 110 frames at 5 Hz, and one event:

- ``hold``: a crossing distractor (a ccf look-alike) walks in the line of sight between camera
  and target for 3 s (``crossing_hold_s``): the target is hidden in the middle of the image;
- ``away``: the robot turns 80 deg away for 2 s at 9 s and back (``look_away_s``): the target
  leaves the image at a side and comes back.

Each scene is rendered once (``make_scene_files``, the sprite bank cached under export.cache_dir),
then the real pipeline (default 640 detector, the tracker, OCBP re-ID at the 5 Hz loop rate) runs
once per row: ``chosen`` (the defaults) and rows that turn reid.target settings off (ROWS).
Per run: the target figures of ``eval_scene`` and a timeline per frame: ``o`` the reported
target is the true one (centre within eval.target_success_px) while tracking, ``R`` the same
after a re-identification, ``X`` it is someone else, ``F`` a target is reported while the true
one is not annotated, ``-`` lost while the true one is annotated, ``_`` no target box while it
is, ``.`` neither. Writes bench/results/<out>.{json,md}.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from edge_app.cli_scenes import load_or_build_bank, make_scene_files  # noqa: E402
from edge_app.config import config_from_dict, load_config  # noqa: E402
from edge_app.eval import scenes as sc  # noqa: E402
from edge_app.runtime.entry import run_pipeline  # noqa: E402
from export.scene_assets import bank_assets, vtest_video  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
RESULTS = ROOT / "bench" / "results"
BASE = {"follow_distance_m": 1.0, "window_frames": 110}
EVENTS = {"hold": {"crossing_hold_s": 3.0, "target_crossings": 1},
          "away": {"look_away_s": 9.0, "target_crossings": 0}}
OFF_15K = {"exit_tall_fraction": 1.0, "clear_gate": False, "own_suspect_candidate": False, "occluder_ratio": 0.0}
ROWS = {"chosen": {}, "before-15k": OFF_15K, "exit-all-edges": {"exit_tall_fraction": 1.0},
        "no-occluder": {"occluder_ratio": 0.0}}
KEYS = ("target_success_rate", "target_losses", "target_recoveries", "reappearances_found",
        "reappearances_missed", "reid_delay_s_mean")


def timeline(gt: dict, records: dict, px: float) -> str:
    """One character per frame (module doc)."""
    out = []
    for f in sorted(gt):
        tg = records.get(f - 1, {}).get("target") or {}
        boxes = {p["id"]: p["box"] for p in records.get(f - 1, {}).get("persons", []) if p.get("id") is not None}
        box, g = boxes.get(tg.get("id")), gt[f]
        if box is None:
            out.append("." if g is None else ("-" if tg.get("state") == "lost" else "_"))
            continue
        ok = g is not None and np.hypot((box[0] + box[2] - g[0] - g[2]) / 2, (box[1] + box[3] - g[1] - g[3]) / 2) < px
        out.append(("R" if tg.get("state") == "reidentified" else "o") if ok else ("F" if g is None else "X"))
    return "".join(out)


def run_row(cfg, scene_dir: Path, row: str, tracker: str) -> dict:
    t = dataclasses.replace(cfg.reid.target, **ROWS[row])
    run_cfg = dataclasses.replace(cfg, reid=dataclasses.replace(cfg.reid, target=t))
    out = scene_dir / f"run-{tracker}-{row}"
    t0 = time.time()
    fig = sc.eval_scene(str(scene_dir), run_cfg, tracker=tracker, out_dir=str(out), runner=run_pipeline)
    line = timeline(sc.read_gt_target(str(scene_dir)), sc.read_frames_jsonl(str(out / "frames.jsonl")),
                    cfg.eval.target_success_px)
    return {"row": row, "tracker": tracker, **{k: fig.get(k) for k in KEYS}, "wrong_frames": line.count("X"),
            "timeline": line, "wall_s": round(time.time() - t0, 1)}


def markdown(result: dict) -> str:
    m = result["meta"]
    lines = [f"# Made scenes: a close target lost and back (`bench/scene_events.py`)", "",
             f"Command: `{m['command']}`; commit {m['commit']}; load {m['load']}.", "",
             "Timeline per frame: o tracking the true target, R the true target after a re-identification, "
             "X someone else, F a target while the true one is not annotated, - lost, _ no target box, . neither.",
             "", "| event | scene | row | success | reappearances found / missed | delay s | X frames | timeline |",
             "|---|---|---|---|---|---|---|---|"]
    for r in result["runs"]:
        s = r["target_success_rate"]
        d = r["reid_delay_s_mean"]
        lines.append(f"| {r['event']} | {r['scene']} | {r['row']} | {'-' if s is None else f'{s:.3f}'} | "
                     f"{r['reappearances_found']} / {r['reappearances_missed']} | {'-' if d is None else f'{d:.1f}'} | "
                     f"{r['wrong_frames']} | `{r['timeline']}` |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", nargs="+", default=list(EVENTS), choices=list(EVENTS))
    ap.add_argument("--scenes", nargs="+", default=["hotel", "eth", "zara01"])
    ap.add_argument("--rows", nargs="+", default=["chosen", "before-15k"], choices=list(ROWS))
    ap.add_argument("--tracker", default="appearance")
    ap.add_argument("--work", default="/tmp/scene-events")
    ap.add_argument("--out", default="scene_events")
    args = ap.parse_args(argv)
    base = load_config(None)
    load0 = Path("/proc/loadavg").read_text().split()[0]
    runs = []
    for event in args.events:
        cfg = config_from_dict({"eval": {"scenes": {**BASE, **EVENTS[event]}}})
        s = sc.scenes_settings(cfg)
        bank = load_or_build_bank(cfg, s, lambda: bank_assets(cfg, s, str(DATA / "reid" / "ccf")))
        for name in args.scenes:
            d = Path(args.work) / f"{event}-{name}"
            make_scene_files(str(DATA / "groups" / name), "following", 0, str(d), cfg, bank=bank,
                             vtest_video=vtest_video(cfg))
            for row in args.rows:
                r = {"event": event, "scene": name, **run_row(base, d, row, args.tracker)}
                print(r["event"], r["scene"], r["row"], {k: r[k] for k in KEYS}, r["timeline"], flush=True)
                runs.append(r)
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    load = f"{load0}-{Path('/proc/loadavg').read_text().split()[0]}"
    result = {"meta": {"command": "python bench/scene_events.py " + " ".join(sys.argv[1:] if argv is None else argv),
                       "commit": commit, "load": load}, "runs": runs}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{args.out}.json").write_text(json.dumps(result, indent=1, default=float))
    (RESULTS / f"{args.out}.md").write_text(markdown(result))
    print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
