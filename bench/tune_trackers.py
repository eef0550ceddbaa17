"""Leave-one-sequence-out choice of our trackers' parameters on the nine MOT15 sequences
(det.txt), so that the figure reported for a held-out sequence was not used to choose.

For each tracker, every point of a small grid (below) runs over all nine sequences, each on
its own clock; TrackEval's HOTA is kept per sequence. For each held-out sequence the point
with the best HOTA pooled over the other eight is chosen and scored on the held-out one;
``loso_pooled_hota`` pools those held-out results (each sequence scored with a setting chosen
without it). Also reported: the defaults (the papers' values), the point chosen on all nine,
and how many of the nine folds chose each point (a setting that holds everywhere is chosen by
all folds). Writes bench/results/tune_trackers-grid<N>.{json,md}.

    .venv/bin/python bench/tune_trackers.py --grid 1   # ours only: no boxmot needed
    .venv/bin/python bench/tune_trackers.py --grid 2   # run after grid 1 (see GRIDS)
"""
from __future__ import annotations

import dataclasses
import itertools
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import tracking as tb  # noqa: E402
from edge_app.eval.mot import hota_results, pooled_hota, scored_sequence  # noqa: E402
from edge_app.tracking.mot_io import detections_per_frame  # noqa: E402
from edge_app.tracking.settings import TrackingSettings  # noqa: E402

# The grid: the parameters that decide when a track starts, how long it coasts and what
# counts as a match. Defaults (the papers' values) are inside every grid.
GRIDS = {
    # grid 1: when a track starts (bytetrack) / is reported (depth_sort) and how long it coasts
    "1": {"bytetrack": {"new_track_threshold": [0.7, 0.8, 0.9], "max_lost_s": [1.0, 2.0]},
          "depth_sort": {"min_hits_s": [0.12, 0.25, 0.4], "max_age_s": [0.5, 1.0, 2.0]}},
    # grid 2 (run after grid 1): bytetrack's first-stage threshold beside its start threshold
    "2": {"bytetrack": {"high_threshold": [0.6, 0.7], "new_track_threshold": [0.7, 0.8, 0.9]},
          "depth_sort": {"min_hits_s": [0.12, 0.25], "max_age_s": [1.0, 2.0]}},
    # grid 3: bytetrack's thresholds as quantiles of the scores seen (a rule free of the detector's
    # score scale, so that one setting can hold for det.txt and our detector); the default
    # (absolute thresholds) is added to the points
    "3": {"bytetrack": {"threshold_scale": ["quantile"], "high_quantile": [0.02, 0.05, 0.1],
                        "new_track_quantile": [0.1, 0.2, 0.3, 0.4, 0.5]}},
    # grid 4: reporting a confirmed track on its prediction through short misses
    "4": {"bytetrack": {"threshold_scale": ["absolute", "quantile"], "report_coasting_s": [0.0, 0.1, 0.2, 0.3]}},
    # grid 5: the later trackers' levers (Hybrid-SORT's height-modulated IoU, OC-SORT's re-update
    # after a miss) with the first-stage IoU gate and the lost-track buffer, beside grid 4's keys
    # (so that every key that moved from its default is chosen inside the folds)
    "5": {"bytetrack": {"threshold_scale": ["absolute", "quantile"], "report_coasting_s": [0.0, 0.1],
                        "iou_kind": ["iou", "height_modulated"], "reupdate_after_miss": [False, True],
                        "first_iou_threshold": [0.15, 0.2], "max_lost_s": [1.0, 2.0]}},
    # grid 6: grid 5 widened to the values looked at on all nine before grid 5 was set
    # (first-stage IoU 0.1-0.3, lost-track buffer up to 3 s), so that choosing those values
    # happens inside the folds too
    "6": {"bytetrack": {"threshold_scale": ["absolute", "quantile"], "report_coasting_s": [0.0, 0.1],
                        "iou_kind": ["iou", "height_modulated"], "reupdate_after_miss": [False, True],
                        "first_iou_threshold": [0.1, 0.15, 0.2, 0.3], "max_lost_s": [1.0, 2.0, 3.0]}},
}
SECTION = {"bytetrack": "bytetrack", "depth_sort": "depth_sort"}


def settings_for(tracker: str, point: dict) -> TrackingSettings:
    base = TrackingSettings()
    sec = getattr(base, SECTION[tracker])
    return dataclasses.replace(base, **{SECTION[tracker]: dataclasses.replace(sec, **point)})


CACHE = ROOT / "bench" / ".cache" / "tune"


def run_point(tracker: str, point: dict, sequences) -> dict:
    """TrackEval HOTA results per sequence for one grid point (cached under bench/.cache/tune)."""
    import pickle
    key = CACHE / f"{tracker}-{json.dumps(point, sort_keys=True)}.pkl"
    if key.exists():
        return pickle.loads(key.read_bytes())
    res = _run_point(tracker, point, sequences)
    key.parent.mkdir(parents=True, exist_ok=True)
    key.write_bytes(pickle.dumps(res))
    return res


def _run_point(tracker: str, point: dict, sequences) -> dict:
    seqs = []
    for name, det, gt, rate, _ in sequences:
        t = tb.OurTracker(tracker, rate, settings_for(tracker, point))
        rows = []
        for d in detections_per_frame(det, max(det.last_frame, gt.last_frame)):
            rows += [(d.frame_index, i, b, s) for i, b, s in t.step(d, None)]
        seqs.append(scored_sequence(name, gt, tb._table(rows)))
    return hota_results(seqs)


def main():
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", choices=sorted(GRIDS), default="1")
    grid_name = ap.parse_args().grid
    sequences = tb.load_sequences()
    names = [s[0] for s in sequences]
    out = {}
    for tracker, grid in GRIDS[grid_name].items():
        keys = list(grid)
        points = [dict(zip(keys, v)) for v in itertools.product(*grid.values())]
        default = {k: getattr(getattr(TrackingSettings(), SECTION[tracker]), k) for k in keys}
        if default not in points:
            points.insert(0, default)
        res = [run_point(tracker, p, sequences) for p in points]
        d_idx = points.index(default)
        folds, held = {}, {}
        for h in names:
            rest = [n for n in names if n != h]
            best = max(range(len(points)), key=lambda i: pooled_hota(res[i], rest))
            folds[h] = best
            held[h] = res[best][h]
        from trackeval.metrics import HOTA
        import numpy as np
        loso = float(np.mean(HOTA().combine_sequences(held)["HOTA"]))
        all_best = max(range(len(points)), key=lambda i: pooled_hota(res[i], names))
        counts = {}
        for i in folds.values():
            counts[json.dumps(points[i])] = counts.get(json.dumps(points[i]), 0) + 1
        out[tracker] = {
            "grid": grid, "default": default, "default_hota": pooled_hota(res[d_idx], names),
            "default_per_sequence": {n: pooled_hota(res[d_idx], [n]) for n in names},
            "loso_pooled_hota": loso,
            "loso_per_sequence": {n: {"chosen": points[folds[n]], "hota": pooled_hota(res[folds[n]], [n])}
                                  for n in names},
            "chosen_on_all_nine": points[all_best], "its_hota_on_all_nine": pooled_hota(res[all_best], names),
            "times_chosen": counts,
        }
        print(tracker, json.dumps({k: out[tracker][k] for k in ("default_hota", "loso_pooled_hota",
                                                                  "chosen_on_all_nine", "times_chosen")}))
    meta = {"when": time.strftime("%Y-%m-%d %H:%M"), "load": list(os.getloadavg()), "grid": grid_name}
    res_dir = ROOT / "bench" / "results"
    (res_dir / f"tune_trackers-grid{grid_name}.json").write_text(json.dumps({"meta": meta, "trackers": out}, indent=1))
    lines = [f"# Leave-one-sequence-out parameter choice, nine MOT15 sequences (det.txt), grid {grid_name}", "",
             f"{meta['when']}, load {meta['load'][0]:.1f}. HOTA (TrackEval) pooled over the nine; "
             "LOSO = each sequence scored with the grid point best on the other eight.", "",
             "| tracker | grid | default HOTA | LOSO HOTA | best on all nine (in-sample) | folds choosing it |",
             "|---|---|---|---|---|---|"]
    for t, v in out.items():
        lines.append(f"| {t} | {json.dumps(v['grid'])} | {v['default_hota']:.3f} | {v['loso_pooled_hota']:.3f} | "
                     f"{json.dumps(v['chosen_on_all_nine'])} {v['its_hota_on_all_nine']:.3f} | "
                     f"{v['times_chosen'].get(json.dumps(v['chosen_on_all_nine']), 0)} of 9 |")
    lines += ["", "Per held-out sequence (HOTA with the default / with the LOSO choice):", "",
              "| tracker | sequence | default | LOSO | chosen |", "|---|---|---|---|---|"]
    for t, v in out.items():
        for n in names:
            c = v["loso_per_sequence"][n]
            lines.append(f"| {t} | {n} | {v['default_per_sequence'][n]:.3f} | {c['hota']:.3f} | "
                         f"{json.dumps(c['chosen'])} |")
    (res_dir / f"tune_trackers-grid{grid_name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
