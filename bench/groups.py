"""Group detection / tracking benchmark on the real ETH/UCY trajectories.

Writes bench/results/groups.json and groups.md:
- group F1 (T = 2/3 and T = 1) per scene for REGROUP image-space on the virtual camera,
  REGROUP metric on world positions (everyone, top-down, as T-DANTE) and on the virtual
  camera's camera-frame positions, NCuts (K = 2) and self-tuning SC on the camera boxes,
  with the published DANTE / T-DANTE F1 beside them;
- group-tracking MOTA / IDF1 on the virtual camera, still and moving (person tracks with
  the true ids, and with edge_app's SORT tracker where it is available);
- per-frame cost of detect + CIF + track (GroupPipeline.update) for 10, 20, 50, 200 people.

Run: .venv/bin/python bench/groups.py [--data ../shared/data/groups] [--quick]
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from edge_app.config import Config  # noqa: E402
from edge_app.eval.groups import eval_groups  # noqa: E402
from edge_app.eval.sim import CameraPose, person_boxes  # noqa: E402
from edge_app.groups import GroupPipeline  # noqa: E402
from edge_app.types import Track  # noqa: E402

SCENES = ("eth", "hotel", "zara01")
PUBLISHED_F1_23 = {"eth": {"DANTE": 0.515, "T-DANTE": 0.609}, "hotel": {"DANTE": 0.476, "T-DANTE": 0.533},
                   "zara01": {"DANTE": 0.828, "T-DANTE": 0.826}}  # T-DANTE paper, via data README
DETECTION_ROWS = (("regroup", "still", "REGROUP image, virtual camera (still)"),
                  ("regroup", "moving", "REGROUP image, virtual camera (moving)"),
                  ("regroup-metric", "world", "REGROUP metric, world positions"),
                  ("regroup-metric", "still", "REGROUP metric, virtual camera xyz (still)"),
                  ("ncuts", "still", "NCuts K=2, virtual camera (still)"),
                  ("stsc", "still", "self-tuning SC, virtual camera (still)"))
SIZES = (10, 20, 50, 200)
KEEP = ("f1_23", "f1_1", "precision_23", "recall_23", "precision_1", "recall_1",
        "true_groups", "detected_groups", "frames", "crowded_share", "person_tracks")


def _pick(f: dict, box_pr: bool = True) -> dict:
    out = {k: f[k] for k in KEEP if k in f}
    if "mot" in f:
        out["mot"] = f["mot"]
    if box_pr and "box_pr" in f:
        out["box_pr"] = {t: {k: round(v, 4) for k, v in pr.items()} for t, pr in f["box_pr"].items()}
    return out


def synthetic_tracks(n: int, frames: int, config: Config, seed: int = 0) -> list[list[Track]]:
    """``n`` people in groups of 1-3 walking to and fro in front of a still camera (person tracks)."""
    rng = np.random.default_rng(seed)
    sim = config.eval.sim
    pose = CameraPose(0.0, 0.0, sim.camera_height_m, 0.0, 0.0)
    sizes = []
    while sum(sizes) < n:
        sizes.append(int(min(rng.integers(1, 4), n - sum(sizes))))
    ground, vel = [], []
    for size in sizes:
        centre = np.array([rng.uniform(4.0, 15.0), 0.0])
        centre[1] = rng.uniform(-0.6, 0.6) * centre[0]
        v = rng.normal(0, 0.3, 2)
        for k in range(size):
            ground.append(centre + [0.0, 0.7 * k])
            vel.append(v)
    ground, vel = np.array(ground), np.array(vel)
    out = []
    for k in range(frames):  # back and forth, so nobody walks behind the camera
        boxes, depth = person_boxes(ground + vel * 4.0 * np.sin(2 * np.pi * k / 100), pose, sim)
        out.append([Track(id=i + 1, box=boxes[i], score=1.0, xyz=np.array([0.0, 0.0, depth[i]]))
                    for i in range(n) if np.all(np.isfinite(boxes[i]))])
    return out


def time_pipeline(config: Config, frames: int, repeats: int = 3) -> dict:
    """Per-frame GroupPipeline.update cost; the machine is shared, so each size runs
    ``repeats`` times on fresh pipelines and the repeat with the lowest mean is reported."""
    sim = config.eval.sim
    out = {}
    for n in SIZES:
        per_frame = synthetic_tracks(n, frames + 5, config)
        runs = []
        for _ in range(repeats):
            gc.collect()
            pipe = GroupPipeline(config.groups)
            times = []
            for k, tracks in enumerate(per_frame):
                t0 = time.perf_counter()
                pipe.update(tracks, (sim.image_width, sim.image_height))
                if k >= 5:  # warm-up frames left out
                    times.append((time.perf_counter() - t0) * 1e3)
            runs.append(np.array(times))
        t = min(runs, key=np.mean)
        out[str(n)] = {"mean_ms": float(t.mean()), "p50_ms": float(np.median(t)),
                       "p95_ms": float(np.percentile(t, 95)), "frames": len(t),
                       "repeat_means_ms": [float(r.mean()) for r in runs],
                       "mean_people_in_view": float(np.mean([len(x) for x in per_frame]))}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "groups"))
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    ap.add_argument("--quick", action="store_true", help="first 200 frames per scene only")
    args = ap.parse_args()
    config = Config()
    max_frames = 200 if args.quick else None
    results = {"scenes": {}, "tracking": {}, "timing_ms": {}, "published_f1_23": PUBLISHED_F1_23,
               "machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine(),
                           "cores": os.cpu_count()},
               "notes": "virtual camera: edge_app.eval.sim defaults (640x360, f=460 px, 1.2 m high, level); "
                        "person tracks carry the true ids unless 'person_tracks' says otherwise"}
    # Timing first, in a fresh process (after the accuracy runs the heap is large and the
    # garbage collector's full passes show up as 5 ms spikes); gc.collect() before each repeat.
    results["timing_ms"] = time_pipeline(config, frames=200)
    t_start = time.time()
    for scene in SCENES:
        d = os.path.join(args.data, scene)
        rows = {}
        for method, camera, label in DETECTION_ROWS:
            rows[f"{method}/{camera}"] = dict(_pick(eval_groups(d, method, camera, config, max_frames=max_frames)),
                                              label=label)
        results["scenes"][scene] = rows
        track_rows = {f"true ids/{cam}": _pick(eval_groups(d, "regroup", cam, config, max_frames=max_frames), False)
                      for cam in ("still", "moving")}
        try:
            for cam in ("still", "moving"):
                track_rows[f"sort/{cam}"] = _pick(eval_groups(d, "regroup", cam, config, max_frames=max_frames,
                                                              person_tracker="sort"), False)
        except ImportError as e:  # edge_app.tracking not importable yet
            results["notes"] += f"; SORT rows skipped ({e})"
        results["tracking"][scene] = track_rows
    results["accuracy_seconds"] = time.time() - t_start

    goals = {
        "metric_world_beats_tdante_every_scene": all(
            results["scenes"][s]["regroup-metric/world"]["f1_23"] > PUBLISHED_F1_23[s]["T-DANTE"] for s in SCENES),
        "image_regroup_precision_beats_both_spectral_every_scene": all(
            results["scenes"][s]["regroup/still"]["precision_23"] >
            max(results["scenes"][s]["ncuts/still"]["precision_23"], results["scenes"][s]["stsc/still"]["precision_23"])
            for s in SCENES),
        "under_1ms_for_20_people": results["timing_ms"]["20"]["mean_ms"] < 1.0,
    }
    results["goals"] = goals
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "groups.json"), "w") as fh:
        json.dump(results, fh, indent=2)
    md = render_markdown(results)
    with open(os.path.join(args.out, "groups.md"), "w") as fh:
        fh.write(md)
    print(md)
    return 0


def render_markdown(r: dict) -> str:
    L = ["# Group detection and tracking (ETH/UCY trajectories)", "",
         "Group F1 with the T = 2/3 and T = 1 member-overlap criteria, pooled over all annotated frames. "
         "Virtual camera = `edge_app.eval.sim` defaults; person tracks carry the true ids. "
         "DANTE / T-DANTE: published F1 (T = 2/3, world coordinates, T-DANTE paper).", ""]
    L.append("| scene | method | P 2/3 | R 2/3 | F1 2/3 | F1 T=1 | true groups | DANTE | T-DANTE |")
    L.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for scene, rows in r["scenes"].items():
        pub = r["published_f1_23"][scene]
        for key, f in rows.items():
            L.append(f"| {scene} | {f['label']} | {f['precision_23']:.3f} | {f['recall_23']:.3f} | "
                     f"{f['f1_23']:.3f} | {f['f1_1']:.3f} | {f['true_groups']} | {pub['DANTE']:.3f} | {pub['T-DANTE']:.3f} |")
    L += ["", "## Group tracking (REGROUP image-space, virtual camera; CLEAR MOT via motmetrics, IoU >= 0.5)", "",
          "| scene | person tracks / camera | MOTA | IDF1 | IDs | FP | FN | MT | ML | GT | F1 2/3 |",
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for scene, rows in r["tracking"].items():
        for key, f in rows.items():
            m = f["mot"]
            L.append(f"| {scene} | {key} | {m['MOTA']:.3f} | {m['IDF1']:.3f} | {m['IDs']} | {m['FP']} | {m['FN']} | "
                     f"{m['MT']} | {m['ML']} | {m['GT']} | {f['f1_23']:.3f} |")
    L += ["", f"## Per-frame cost of detect + CIF + track (GroupPipeline.update, {r['machine']['cores']} cores)", "",
          "Synthetic walking groups of 1-3 in front of the camera; best of 3 repeats of 200 frames.", "",
          "| people | in view | mean ms | p50 ms | p95 ms | means of the 3 repeats |", "| --- | --- | --- | --- | --- | --- |"]
    for n, t in r["timing_ms"].items():
        L.append(f"| {n} | {t['mean_people_in_view']:.1f} | {t['mean_ms']:.3f} | {t['p50_ms']:.3f} | {t['p95_ms']:.3f} | "
                 + ", ".join(f"{v:.3f}" for v in t["repeat_means_ms"]) + " |")
    L += ["", "## Goals", ""] + [f"- {k}: {'met' if v else 'NOT met'}" for k, v in r["goals"].items()]
    L += ["", f"Notes: {r['notes']}.", ""]
    return "\n".join(L)


if __name__ == "__main__":
    sys.exit(main())
