"""Group detection / tracking benchmark on the real ETH/UCY trajectories (eth, hotel, zara01).

Writes bench/results/groups.json, groups.md and groups_fig5_{still,moving}.png:
- leave-one-scene-out: every tuned parameter chosen on two scenes (mean group F1, T = 2/3)
  and reported on the third, beside the all-scene fit and the defaults, for REGROUP
  image-space (still / moving virtual camera) and metric (world positions as T-DANTE;
  camera-frame positions, still / moving); coarse grids, stage by stage (detection, then
  crowd); the grid, its size and its cost are in the output;
- the REGROUP paper's Table I columns for each detector x the REGROUP group tracker
  (REGROUP, REGROUP metric, NCuts+K, self-tuning SC): P, R, MT, ML, FP, FN, IDsw, MOTA,
  MOTP (IoU %), ms per frame; the member-overlap stage ablated; SORT person tracks;
- group-track MOTA before / after this issue's fixes (bench/results/groups_before.json:
  the same evaluation run on commit 4c49bfc);
- Fig. 5: group-box precision and recall vs IoU 0.1 .. 0.9 (PNG beside the JSON);
- cost of detect + CIF + track (GroupPipeline.update) for 10, 20, 50, 200 people.

Run: .venv/bin/python bench/groups.py [--data ../shared/data/groups] [--quick]
"""
from __future__ import annotations

import argparse
import dataclasses
import gc
import itertools
import json
import os
import platform
import sys
import time
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from edge_app.config import Config  # noqa: E402
from edge_app.eval.groups import IOU_THRESHOLDS, camera_scores, world_scores  # noqa: E402
from edge_app.eval.sim import CameraPose, VirtualCamera, load_scene, person_boxes  # noqa: E402
from edge_app.groups import GroupPipeline  # noqa: E402
from edge_app.types import Track  # noqa: E402

SCENES = ("eth", "hotel", "zara01")
PUBLISHED_F1_23 = {"eth": {"DANTE": 0.515, "T-DANTE": 0.609}, "hotel": {"DANTE": 0.476, "T-DANTE": 0.533},
                   "zara01": {"DANTE": 0.828, "T-DANTE": 0.826}}  # T-DANTE paper, via data README
CROWD_GRID = {"crowd.eta": (3, 4, 6, 1000), "crowd.history_s": (0.25, 0.5, 1.0, 2.0)}  # eta 1000: never crowded
NEWCOMERS = ("apart", "join")  # the crowd rule for people without a group-track id (crowd.py)
GRIDS = {
    "image": ({"image.alpha": (0.7, 0.8, 0.9), "image.kappa_px": (10.0, 20.0, 40.0),
               "image.beta_rule": ("mean", "min", "max")}, CROWD_GRID, {"crowd.newcomers": NEWCOMERS}),
    "metric-world": ({"metric.max_distance_m": (1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.4),
                      "metric.max_speed_difference_mps": (0.3, 0.5, 0.7, 1.0),
                      "metric.standing_speed_mps": (0.1, 0.3, 0.5)},),
    "metric-camera": ({"metric.max_distance_m": (0.8, 1.0, 1.2, 1.4, 1.6, 2.0),
                       "metric.max_speed_difference_mps": (0.5, 0.7, 1.0, 1.5)}, CROWD_GRID,
                      {"crowd.newcomers_metric": NEWCOMERS}),
}
VARIANTS = (("regroup", "still", "image"), ("regroup", "moving", "image"),
            ("regroup-metric", "world", "metric-world"),
            ("regroup-metric", "still", "metric-camera"), ("regroup-metric", "moving", "metric-camera"))
DETECTORS = (("regroup", "REGROUP"), ("regroup-metric", "REGROUP metric"), ("ncuts", "NCuts+K (K=2)"),
             ("stsc", "self-tuning SC"))
SIZES = (10, 20, 50, 200)
# 4c49bfc's frame counts (T 10, n_init 3, A_max 100) at the eval's 2.5 Hz: the crowd-history
# fix alone, without the units fix, for the before / after attribution.
OLD_COUNTS = "REGROUP, crowd fix only (old frame counts at 2.5 Hz)"
OLD_COUNT_PARAMS = {"crowd.history_s": 4.0, "track.n_init_s": 1.2, "track.max_age_s": 40.0}
JOIN = "REGROUP, crowd newcomers join (the earlier rule)"
CROWD_OFF = "REGROUP, crowd rule off (eta never reached)"
GUARD = "REGROUP, motion needs a shared member (opt-in identity guard)"


def with_params(settings, params: dict):
    """``settings`` with dotted keys (``image.alpha``) replaced."""
    for key, value in params.items():
        section, name = key.split(".")
        settings = dataclasses.replace(settings, **{section: dataclasses.replace(getattr(settings, section),
                                                                                 **{name: value})})
    return settings


class Runner:
    """Scenes, their virtual-camera frames (rendered once) and cached F1 evaluations."""

    def __init__(self, data: str, config: Config, max_frames):
        self.config, self.max_frames = config, max_frames
        self.scenes = {s: load_scene(os.path.join(data, s)) for s in SCENES}
        self._frames: dict = {}
        self._f1: dict = {}
        self.evaluations, self.seconds = 0, 0.0

    def frames(self, scene: str, camera: str) -> list:
        key = (scene, camera)
        if key not in self._frames:
            cam = VirtualCamera(self.scenes[scene], self.config.eval.sim, camera)
            self._frames[key] = list(cam.frames(self.max_frames))
        return self._frames[key]

    def settings(self, method: str, params: dict):
        return with_params(dataclasses.replace(self.config.groups, method=method), params)

    def f1(self, scene: str, method: str, camera: str, params: dict) -> float:
        key = (scene, method, camera, tuple(sorted(params.items())))
        if key not in self._f1:
            t0 = time.perf_counter()
            s = self.settings(method, params)
            if camera == "world":
                fig = world_scores(self.scenes[scene], s, self.config.eval.sim.annotation_interval_s,
                                   self.max_frames)
            else:
                fig = camera_scores(self.frames(scene, camera), s, self.config.eval.sim, mot=False, boxes=False)
            self._f1[key] = fig["f1_23"]
            self.evaluations += 1
            self.seconds += time.perf_counter() - t0
        return self._f1[key]

    def full(self, scene: str, method: str, camera: str, params: dict, tracker: str = "") -> dict:
        s = self.settings(method, params)
        if camera == "world":
            return world_scores(self.scenes[scene], s, self.config.eval.sim.annotation_interval_s, self.max_frames)
        person_tracker = None
        if tracker:
            from edge_app.tracking import make_tracker
            person_tracker = make_tracker(dataclasses.replace(self.config.tracking, tracker=tracker))
        return camera_scores(self.frames(scene, camera), s, self.config.eval.sim, person_tracker)


def grid_points(grid: dict) -> list[dict]:
    keys = list(grid)
    return [dict(zip(keys, values)) for values in itertools.product(*(grid[k] for k in keys))]


def default_distance(params: dict, config: Config) -> int:
    """How many values differ from the defaults (ties go to the paper's / our defaults)."""
    base = config.groups
    return sum(getattr(getattr(base, k.split(".")[0]), k.split(".")[1]) != v for k, v in params.items())


def loso(run: Runner, method: str, camera: str, stages) -> dict:
    """Stage by stage, each fold picks the grid point with the best mean F1 on its two
    training scenes ("all": on all three, the in-sample fit)."""
    folds = SCENES + ("all",)
    chosen = {f: {} for f in folds}
    for stage in stages:
        points = grid_points(stage)
        for fold in folds:
            train = [s for s in SCENES if s != fold]
            score = lambda p: (round(np.mean([run.f1(s, method, camera, {**chosen[fold], **p})  # noqa: E731
                                              for s in train]), 4), -default_distance(p, run.config))
            chosen[fold].update(max(points, key=score))
    out = {"held_out": {}, "all_fit": {}, "defaults": {}, "chosen": chosen}
    for s in SCENES:
        out["held_out"][s] = run.f1(s, method, camera, chosen[s])
        out["all_fit"][s] = run.f1(s, method, camera, chosen["all"])
        out["defaults"][s] = run.f1(s, method, camera, {})
    return out


def table_one(run: Runner) -> dict:
    """Table I columns per scene for each detector x REGROUP tracker, still and moving."""
    rows = {}
    for scene in SCENES:
        for camera in ("still", "moving"):
            cases = [(m, label, {}, "") for m, label in DETECTORS]
            cases += [("regroup", "REGROUP, no member-overlap stage", {"track.member_matching": False}, ""),
                      ("regroup", OLD_COUNTS, OLD_COUNT_PARAMS, ""),
                      ("regroup", JOIN, {"crowd.newcomers": "join"}, ""),
                      ("regroup", CROWD_OFF, {"crowd.eta": 1000}, ""),
                      ("regroup", GUARD, {"track.motion_needs_member": True}, ""),
                      ("regroup", "REGROUP on SORT person tracks", {}, "sort")]
            for method, label, params, tracker in cases:
                f = run.full(scene, method, camera, params, tracker)
                m = f["mot"]
                rows[f"{scene}/{camera}/{label}"] = {
                    "scene": scene, "camera": camera, "detector": label, "P": f["precision_23"],
                    "R": f["recall_23"], "F1": f["f1_23"], "MT": m["MT"], "ML": m["ML"], "FP": m["FP"],
                    "FN": m["FN"], "IDsw": m["IDs"], "MOTA": m["MOTA"], "MOTP_IoU_pct": m["MOTP_IoU_pct"],
                    "IDF1": m["IDF1"], "GT": m["GT"], "ms_per_frame": f["ms_per_frame"],
                    "box_pr": f.get("box_pr"), "detected_groups": f["detected_groups"],
                    "true_groups": f["true_groups"]}
    return rows


def fig5(rows: dict, camera: str) -> dict:
    """Group-box P and R per IoU threshold, pooled over the scenes, per detector."""
    out = {}
    for method, label in DETECTORS:
        tp_p = {t: 0.0 for t in IOU_THRESHOLDS}
        n_det = n_true = 0
        for r in rows.values():
            if r["detector"] != label or r["camera"] != camera or not r["box_pr"]:
                continue
            n_det += r["detected_groups"]
            n_true += r["true_groups"]
            for t in IOU_THRESHOLDS:
                tp_p[t] += r["box_pr"][f"{t:.1f}"]["precision"] * r["detected_groups"]
        out[label] = {f"{t:.1f}": {"precision": tp_p[t] / max(n_det, 1), "recall": tp_p[t] / max(n_true, 1)}
                      for t in IOU_THRESHOLDS}
    return out


def plot_fig5(curves: dict, path: str, title: str):
    """Fig. 5 as the paper draws it: precision and recall panels against the IoU threshold."""
    from edge_app import plots
    fig, axes = plots.new_figure(1, 2, size=(9.0, 3.8), sharey=True)
    for label, c in curves.items():
        x = [float(t) for t in c]
        axes[0, 0].plot(x, [v["precision"] for v in c.values()], "-o", ms=3.5, label=label)
        axes[0, 1].plot(x, [v["recall"] for v in c.values()], "-o", ms=3.5, label=label)
    for ax, name in zip(axes[0], ("precision", "recall")):
        ax.set_xlabel("IoU threshold")
        ax.set_title(f"group detection {name}", fontsize=10)
        ax.set_xlim(0.05, 0.95)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("fraction of group boxes")
    axes[0, 1].legend(fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=9)
    plots.save(fig, path)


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
    """Per-frame GroupPipeline.update cost at 5 Hz stamps, wall clock and this process's
    CPU time (the machine is shared: the CPU time is what the frame costs, the wall clock
    adds waiting for a core). Each size runs ``repeats`` times on fresh pipelines; the
    repeat with the lowest mean CPU time counts."""
    sim = config.eval.sim
    out = {}
    for n in SIZES:
        per_frame = synthetic_tracks(n, frames + 5, config)
        runs = []
        for _ in range(repeats):
            gc.collect()
            pipe = GroupPipeline(config.groups)
            wall, cpu = [], []
            for k, tracks in enumerate(per_frame):
                t0, c0 = time.perf_counter(), time.process_time()
                pipe.update(tracks, (sim.image_width, sim.image_height), SimpleNamespace(t=0.2 * k))
                if k >= 5:  # warm-up frames left out
                    wall.append((time.perf_counter() - t0) * 1e3)
                    cpu.append((time.process_time() - c0) * 1e3)
            runs.append((np.array(wall), np.array(cpu)))
        w, c = min(runs, key=lambda r: r[1].mean())
        out[str(n)] = {"cpu_mean_ms": float(c.mean()), "cpu_p50_ms": float(np.median(c)),
                       "wall_mean_ms": float(w.mean()), "wall_p50_ms": float(np.median(w)),
                       "wall_p95_ms": float(np.percentile(w, 95)), "frames": len(w),
                       "repeat_cpu_means_ms": [float(r[1].mean()) for r in runs],
                       "mean_people_in_view": float(np.mean([len(x) for x in per_frame])),
                       "load": list(os.getloadavg())}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "groups"))
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    ap.add_argument("--quick", action="store_true", help="first 200 frames per scene only")
    ap.add_argument("--only", choices=["loso", "table", "timing"], nargs="*", default=None,
                    help="recompute only these parts; the rest comes from the existing groups.json")
    args = ap.parse_args()
    config = Config()
    parts = set(args.only or ("loso", "table", "timing"))
    previous = {}
    if args.only:
        with open(os.path.join(args.out, "groups.json")) as fh:
            previous = json.load(fh)
    results = {"published_f1_23": PUBLISHED_F1_23, "load_before": os.getloadavg(),
               "machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine(),
                           "cores": os.cpu_count()},
               "notes": "virtual camera: edge_app.eval.sim defaults (640x360, f=460 px, 1.2 m high, level, "
                        "2.5 Hz annotations); person tracks carry the true ids unless a row says SORT"}
    # Timing first, in a fresh process (after the accuracy runs the heap is large).
    keep = ("timing_ms",) if "timing" not in parts else ()
    keep += ("loso", "grid", "grid_cost", "loso_seconds") if "loso" not in parts else ()
    keep += ("table1", "table1_seconds", "fig5") if "table" not in parts else ()
    results.update({k: previous[k] for k in keep})
    if "timing" in parts:
        results["timing_ms"] = time_pipeline(config, frames=200)
    run = Runner(args.data, config, 200 if args.quick else None)
    if "loso" in parts:
        t0 = time.time()
        results["loso"] = {f"{m}/{c}": loso(run, m, c, GRIDS[g]) for m, c, g in VARIANTS}
        results["grid"] = {g: [{k: list(v) for k, v in st.items()} for st in stages] for g, stages in GRIDS.items()}
        results["grid_cost"] = {"evaluations": run.evaluations, "seconds": run.seconds,
                                "seconds_per_evaluation": run.seconds / max(run.evaluations, 1)}
        results["loso_seconds"] = time.time() - t0
    if "table" in parts:
        t1 = time.time()
        results["table1"] = table_one(run)
        results["table1_seconds"] = time.time() - t1
        results["fig5"] = {cam: fig5(results["table1"], cam) for cam in ("still", "moving")}
    results["load_after"] = os.getloadavg()
    before_path = os.path.join(args.out, "groups_before.json")
    if os.path.exists(before_path):
        with open(before_path) as fh:
            results["before"] = json.load(fh)
    held = results["loso"]["regroup-metric/world"]["held_out"]
    results["goals"] = {
        "metric_world_beats_tdante_under_loso_every_scene": all(
            held[s] > PUBLISHED_F1_23[s]["T-DANTE"] for s in SCENES),
        "under_1ms_cpu_per_frame_for_20_people": results["timing_ms"]["20"]["cpu_mean_ms"] < 1.0,
    }
    if "before" in results:  # image REGROUP, true-id person tracks, paper defaults
        after = {k: results["table1"][k.replace("/true ids", "/REGROUP")]["MOTA"]
                 for k in results["before"]["rows"] if k.endswith("/true ids")}
        results["mota_change"] = {k: v - results["before"]["rows"][k]["mot"]["MOTA"] for k, v in after.items()}
        results["goals"]["group_track_mota_kept_or_raised_every_scene_and_camera"] = all(
            d >= -1e-9 for d in results["mota_change"].values())
    os.makedirs(args.out, exist_ok=True)
    for cam in ("still", "moving") if "table" in parts else ():
        plot_fig5(results["fig5"][cam], os.path.join(args.out, f"groups_fig5_{cam}.png"),
                  f"Group-box P/R vs IoU, {cam} virtual camera, eth+hotel+zara01 pooled, true-id person tracks")
    for r in results["table1"].values():
        r.pop("box_pr", None)  # in fig5 (pooled); per row it would double the file
    with open(os.path.join(args.out, "groups.json"), "w") as fh:
        json.dump(results, fh, indent=2)
    md = render_markdown(results)
    with open(os.path.join(args.out, "groups.md"), "w") as fh:
        fh.write(md)
    print(md)
    return 0


def _fmt(v, nd=3):
    if v is None:
        return "-"
    return f"{v:.{nd}f}" if isinstance(v, float) else str(v)


def render_markdown(r: dict) -> str:
    L = ["# Group detection and tracking (ETH/UCY trajectories: eth, hotel, zara01)", "",
         "Group F1 with the T = 2/3 member-overlap criterion (T-DANTE's), pooled over a scene's annotated "
         "frames (2.5 Hz). Virtual camera = `edge_app.eval.sim` defaults; person tracks carry the true ids "
         "unless a row says SORT. DANTE / T-DANTE: published F1 (T = 2/3, world coordinates, each scene "
         "tested after training on the others).", "",
         f"Load: {', '.join(f'{x:.1f}' for x in r['load_before'])} (1/5/15 min) before, "
         f"{', '.join(f'{x:.1f}' for x in r['load_after'])} after, on {r['machine']['cores']} cores shared "
         "with other work: timings are comparable within this run only.", "",
         "## Leave-one-scene-out (every tuned parameter chosen on the two other scenes)", "",
         "Each fold picks, stage by stage, the grid point with the best mean F1 on its two training "
         "scenes (ties: the one closest to the defaults) and is reported on the held-out scene. "
         "'all-scene fit' picks on all three and reports on the same three (in-sample). "
         "The group tracker's n_init / A_max / noise are the paper's values and are not tuned "
         "(they do not change the per-frame F1 except through the crowd history).", "",
         "| variant | scene | defaults | held out (LOSO) | all-scene fit | T-DANTE | chosen on the other two |",
         "| --- | --- | --- | --- | --- | --- | --- |"]
    for key, v in r["loso"].items():
        for s in SCENES:
            ch = ", ".join(f"{k}={val}" for k, val in v["chosen"][s].items())
            L.append(f"| {key} | {s} | {v['defaults'][s]:.3f} | **{v['held_out'][s]:.3f}** | {v['all_fit'][s]:.3f} | "
                     f"{r['published_f1_23'][s]['T-DANTE']:.3f} | {ch} |")
    L += ["", "All-scene fit chose: " + "; ".join(
        f"{k}: " + ", ".join(f"{a}={b}" for a, b in v["chosen"]["all"].items()) for k, v in r["loso"].items()), ""]
    c = r["grid_cost"]
    L += ["Grids (stage by stage): " + "; ".join(
        f"{g}: " + " then ".join("x".join(f"{k} {list(vals)}" for k, vals in st.items()) for st in stages)
        for g, stages in r["grid"].items()),
        "", f"Cost: {c['evaluations']} scene evaluations (F1 only, frames rendered once), {c['seconds']:.0f} s, "
        f"{c['seconds_per_evaluation']:.2f} s each on average.", ""]
    L += ["## Table I columns: detector x REGROUP group tracker (paper defaults)", "",
          "P / R: group detection precision / recall (T = 2/3). MT, ML, FP, FN, IDsw, MOTA: CLEAR MOT of the "
          "confirmed group tracks against the true group boxes (motmetrics, IoU >= 0.5). MOTP: the paper's, "
          "mean IoU of the matches in % (higher is better). ms: GroupPipeline.update per frame.", "",
          "| scene | camera | detector x REGROUP tracker | P | R | F1 | MT | ML | FP | FN | IDsw | MOTA | MOTP (IoU %) | IDF1 | ms |",
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for row in r["table1"].values():
        L.append(f"| {row['scene']} | {row['camera']} | {row['detector']} | {row['P']:.3f} | {row['R']:.3f} | "
                 f"{row['F1']:.3f} | {row['MT']} | {row['ML']} | {row['FP']} | {row['FN']} | {row['IDsw']} | "
                 f"{_fmt(row['MOTA'])} | {_fmt(row['MOTP_IoU_pct'], 1)} | {_fmt(row['IDF1'])} | {row['ms_per_frame']:.2f} |")
    if "before" in r:
        L += ["", "## Group-track MOTA before / after the crowd-history and units fixes", "",
              "Before: the same evaluation on commit 4c49bfc (bench/results/groups_before.json); after: this run "
              "(REGROUP image-space, paper defaults).", "",
              "'crowd fix only': the new crowd history with 4c49bfc's frame counts at 2.5 Hz (T 4 s, n_init "
              "1.2 s, A_max 40 s), so the two fixes' shares show. 'newcomers join': the crowd rule as first "
              "fixed (a person without a group-track id joins the kept group its mates hold); 'crowd off': "
              "eta never reached. 'guard': track.motion_needs_member on (a confirmed track is continued by "
              "motion only with a group that shares a member; MOTA / IDF1 shown, off by default).", "",
              "| scene | camera | person tracks | MOTA before | MOTA crowd fix only | MOTA newcomers join | "
              "MOTA crowd off | MOTA guard | IDF1 guard | MOTA after | after - before | FP before / after | FN before / after | "
              "IDsw before / after | IDF1 before / after | F1 before | F1 after |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for key, b in r["before"]["rows"].items():
            scene, cam, pt = key.split("/")
            label = "REGROUP" if pt == "true ids" else "REGROUP on SORT person tracks"
            a = r["table1"].get(f"{scene}/{cam}/{label}")
            if a is None:
                continue
            alt = {lab: r["table1"].get(f"{scene}/{cam}/{lab}") if pt == "true ids" else None
                   for lab in (OLD_COUNTS, JOIN, CROWD_OFF, GUARD)}
            g = alt[GUARD]
            L.append(f"| {scene} | {cam} | {pt} | {b['mot']['MOTA']:.3f} | "
                     + " | ".join(_fmt(v["MOTA"]) if v else "-" for v in alt.values())
                     + f" | {_fmt(g['IDF1']) if g else '-'}"
                     + f" | {a['MOTA']:.3f} | {a['MOTA'] - b['mot']['MOTA']:+.3f} | {b['mot']['FP']} / {a['FP']} | "
                     f"{b['mot']['FN']} / {a['FN']} | {b['mot']['IDs']} / {a['IDsw']} | {b['mot']['IDF1']:.3f} / "
                     f"{_fmt(a['IDF1'])} | {b['f1_23']:.3f} | {a['F1']:.3f} |")
    L += ["", "## Fig. 5: group-box precision and recall vs IoU (pooled over the scenes)", "",
          "![still](groups_fig5_still.png)", "", "![moving](groups_fig5_moving.png)", ""]
    for cam, curves in r["fig5"].items():
        L.append(f"{cam}: " + "; ".join(f"{lab} P@0.5 {c['0.5']['precision']:.2f} R@0.5 {c['0.5']['recall']:.2f}"
                                        for lab, c in curves.items()))
    L += ["", f"## Per-frame cost of detect + CIF + track (GroupPipeline.update, {r['machine']['cores']} cores)", "",
          "Synthetic walking groups of 1-3 in front of the camera, 5 Hz stamps; best of 3 repeats of 200 frames "
          "by CPU time (this process's `time.process_time`); the wall clock adds the wait for a core on the "
          "shared machine (load in the last column).", "",
          "| people | in view | CPU mean ms | CPU p50 ms | wall mean ms | wall p50 ms | wall p95 ms | CPU means of the repeats | load 1/5/15 |",
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for n, t in r["timing_ms"].items():
        L.append(f"| {n} | {t['mean_people_in_view']:.1f} | {t['cpu_mean_ms']:.3f} | {t['cpu_p50_ms']:.3f} | "
                 f"{t['wall_mean_ms']:.3f} | {t['wall_p50_ms']:.3f} | {t['wall_p95_ms']:.3f} | "
                 + ", ".join(f"{v:.3f}" for v in t["repeat_cpu_means_ms"]) + " | "
                 + ", ".join(f"{x:.1f}" for x in t["load"]) + " |")
    L += ["", "## Goals", ""] + [f"- {k}: {'met' if v else 'NOT met'}" for k, v in r["goals"].items()]
    L += ["", f"Notes: {r['notes']}.", ""]
    return "\n".join(L)


if __name__ == "__main__":
    sys.exit(main())
