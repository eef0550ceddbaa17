"""Detection recall against detect-stage cost (not a test): input size, the band second pass,
INT8, score thresholds, on PETS09-S2L1 (vtest.avi) and TUD-Campus against their MOT15 gt.
Writes bench/results/detector_recall.{json,md,png}.

    .venv/bin/python bench/detector_recall.py [--pets-step 12] [--tud-step 3]

Every setting runs the real ``PoseDetector`` (letterbox, ONNX Runtime CPU, decode, OpenCV
NMS, band merge) on the same frames, one after another on each frame, so their costs are
measured side by side under the same machine load: report the ratios, the load is recorded.
Detections are kept down to score 0.05 and scored with ``edge_app.eval.detection`` (COCO
matching at IoU 0.5; MOT15 rows flagged 0 are not gt): recall and precision at the score
thresholds the trackers use (0.25: the detector default that sort / depth_sort / appearance
see; 0.1 and 0.6: ByteTrack's low and high stages), AP50, and the best recall at
precision >= 0.9 with its threshold. Frames: every ``--pets-step``-th PETS09 frame (video
frame k = gt frame k + 1) and every ``--tud-step``-th TUD-Campus frame.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from edge_app.config import load_config  # noqa: E402
from edge_app.eval.detection import detection_figures  # noqa: E402
from edge_app.inference.pose import PoseDetector  # noqa: E402
from edge_app.tracking.mot_io import keep_rows, read_gt  # noqa: E402
from export.data import vtest_path  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "mot15"
# 1.25x the frame: the rows fitted on PETS09-S2L1, as first measured (the frame's width fills the graph)
BAND_125 = {"enabled": True, "top": 0.15, "bottom": 0.6, "width": 960, "height": 352, "margin_px": 0}
BAND_100 = {"enabled": True, "top": 0.15, "bottom": 0.6, "width": 768, "height": 288, "margin_px": 0}   # native
BAND_M16 = dict(BAND_125, margin_px=16)   # the same rows inside a 16 px margin (1.21x)
# models folder -> the detector settings its export needs (several settings share a folder)
EXPORTS = {
    "m640": {"imgsz": 640, "cpu_precision": "int8", "band": BAND_125},
    "m640b100": {"imgsz": 640, "cpu_precision": "int8", "band": BAND_100},
    "m768": {"imgsz": 768},
    "m960": {"imgsz": 960, "cpu_precision": "int8"},
}
# setting name -> (models folder, detector overrides)
SETTINGS = {
    "640": ("m640", {"imgsz": 640}),
    "768": ("m768", {"imgsz": 768}),
    "960": ("m960", {"imgsz": 960}),
    "640 int8": ("m640", {"imgsz": 640, "cpu_precision": "int8"}),
    "960 int8": ("m960", {"imgsz": 960, "cpu_precision": "int8"}),
    "640 + band 1.25x": ("m640", {"imgsz": 640, "band": BAND_125}),
    "640 + band 1.25x, int8": ("m640", {"imgsz": 640, "cpu_precision": "int8", "band": BAND_125}),
    "640 + band 1.0x, int8": ("m640b100", {"imgsz": 640, "cpu_precision": "int8", "band": BAND_100}),
    # the same band graph, placed from the full pass's own people (no gt, no fixed rows)
    "640 + band 1.21x margin 16, int8": ("m640", {"imgsz": 640, "cpu_precision": "int8", "band": BAND_M16}),
    "640 + band auto margin 0, int8": ("m640", {"imgsz": 640, "cpu_precision": "int8",
                                                "band": dict(BAND_125, placement="auto")}),
    "640 + band auto, int8": ("m640", {"imgsz": 640, "cpu_precision": "int8",
                                       "band": dict(BAND_M16, placement="auto")}),
    # FP32 graphs (what FP16 on a GPU computes, near enough)
    "640 + band auto, fp32": ("m640", {"imgsz": 640, "band": dict(BAND_M16, placement="auto")}),
}
THRESHOLDS = {"0.25": 0.25, "0.1": 0.1, "0.6": 0.6}
FLOOR = 0.05   # detections kept for the precision/recall curve


def cfg_for(folder: str, detector: dict, models_root: Path):
    return load_config(overrides={"detector": dict(detector, conf_threshold=FLOOR),
                                  "export": {"models_dir": str(models_root / folder)}})


def prepare(models_root: Path, names: list) -> None:
    """Export (or check: the export step's cache) the models folders the chosen settings use."""
    from export.run import run_export

    for folder, det in EXPORTS.items():
        if folder not in {SETTINGS[n][0] for n in names}:
            continue
        cfg = load_config(overrides={"detector": det, "export": {"models_dir": str(models_root / folder)}})
        run_export(cfg, only=["detector"])


def frames_of(path: str, step: int):
    """``(MOT frame number, image, scored)`` for every frame (1-based numbers); every
    ``step``-th is scored."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    i = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        yield i + 1, img, i % step == 0
        i += 1
    cap.release()


def is_auto(det) -> bool:
    return getattr(det, "auto_band", None) is not None


def run(settings: dict, sequences: dict) -> dict:
    """{setting: {seq: {"dets": {frame: Detections}, "ms": [..], "band": ..}}}, settings
    interleaved per frame. A setting with an auto band sees every frame in order (its
    placement is learnt from them, as in the loop); the others only the scored ones; costs
    are those of the scored frames."""
    from edge_app.inference.band_placement import AutoBand

    out = {name: {seq: {"dets": {}, "ms": []} for seq in sequences} for name in settings}
    for seq, (path, step) in sequences.items():
        for det in settings.values():
            if is_auto(det):
                det.auto_band = AutoBand(det.settings.band)    # a new camera: placed afresh
        for f, img, scored in frames_of(path, step):
            for name, det in settings.items():
                if not scored and not is_auto(det):
                    continue
                t0 = time.perf_counter()
                d = det.detect(img, f)
                if scored:
                    out[name][seq]["ms"].append((time.perf_counter() - t0) * 1e3)
                    out[name][seq]["dets"][f] = d
        for name, det in settings.items():
            if is_auto(det):
                a = det.auto_band
                out[name][seq]["band"] = {"rows": None if a.current is None else [round(v, 3) for v in a.current],
                                          "why": a.why, "placements": a.placements,
                                          "warmup_frames": a.settings.auto_warmup_frames}
    return out


def figures(gt, dets: dict) -> dict:
    row = {}
    full = detection_figures(gt, dets)
    row["AP50"] = full["AP"]
    row["Rcll@P90"], row["score@P90"] = full["Rcll@Prcn"], full["score@Prcn"]
    for key, t in THRESHOLDS.items():
        cut = {f: (d.boxes[d.scores >= t], d.scores[d.scores >= t]) for f, d in dets.items()}
        fig = detection_figures(gt, cut)
        row[f"Rcll@{key}"], row[f"Prcn@{key}"] = fig["Rcll"], fig["Prcn"]
    row["GT"] = full["GT"]
    return row


def plot(rows: dict, path: Path) -> None:
    from edge_app import plots

    if not plots.available():
        print(plots.HINT)
        return
    fig, axes = plots.new_figure(1, 1, size=(7.5, 4.6))
    ax = axes[0, 0]
    series = (("PETS09-S2L1", "Rcll@P90", "o", "recall at precision >= 0.9 (best score threshold)"),
              ("PETS09-S2L1", "Rcll@0.25", "^", "recall at score >= 0.25 (the default)"),
              ("TUD-Campus", "Rcll@P90", "s", "recall at precision >= 0.9 (best score threshold)"))
    for seq, key, marker, what in series:
        xs = [r["cost_vs_640"] for r in rows.values()]
        ys = [r[seq][key] or 0.0 for r in rows.values()]
        ax.scatter(xs, ys, marker=marker, label=f"{seq}: {what}")
        if key == "Rcll@P90" and seq == "PETS09-S2L1":
            for name, x, y in zip(rows, xs, ys):
                ax.annotate(name, (x, y), fontsize=7, xytext=(4, -3), textcoords="offset points")
    ax.axhline(0.8, color="#999999", lw=0.8, ls=":")
    ax.set_xlabel("detect-stage cost, relative to 640 FP32 (p50, same frames, same run)")
    ax.set_ylabel("recall (IoU 0.5)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, frameon=False, loc="lower right")
    ax.set_title("YOLO11n-pose on CPU: recall vs cost (goal: 0.80 on PETS09-S2L1)", fontsize=10)
    plots.save(fig, path)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pets-step", type=int, default=12)
    ap.add_argument("--tud-step", type=int, default=3)
    ap.add_argument("--models-root", default=str(ROOT / "models" / "bench"))
    ap.add_argument("--only", nargs="+", help="settings to run (default: all)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    ap.add_argument("--replot", action="store_true", help="redraw the PNG from the JSON in --out")
    args = ap.parse_args()
    if args.replot:
        plot(json.loads((Path(args.out) / "detector_recall.json").read_text())["settings"],
             Path(args.out) / "detector_recall.png")
        return
    root = Path(args.models_root)
    names = args.only or list(SETTINGS)
    prepare(root, names)
    settings = {}
    for n in names:
        cfg = cfg_for(*SETTINGS[n], root)
        settings[n] = PoseDetector(cfg.export.models_dir, cfg.detector, cfg.inference)
    base = load_config()
    seqs = {"PETS09-S2L1": (vtest_path(base.export.cache_dir), args.pets_step),
            "TUD-Campus": (str(DATA / "TUD-Campus" / "TUD-Campus.mp4"), args.tud_step)}
    load_before = os.getloadavg()
    t0 = time.time()
    res = run(settings, seqs)
    wall = time.time() - t0
    rows = {}
    for n in names:
        ms = np.concatenate([res[n][s]["ms"] for s in seqs])
        row = {"detect_p50_ms": round(float(np.median(ms)), 1), "detect_p95_ms": round(float(np.percentile(ms, 95)), 1)}
        for s in seqs:
            dets = res[n][s]["dets"]
            gt_all = read_gt(str(DATA / s / "gt" / "gt.txt"))
            gt = keep_rows(gt_all, np.isin(gt_all.frames, list(dets)))
            row[s] = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in figures(gt, dets).items()}
            row[s]["frames"] = len(dets)
            if "band" in res[n][s]:
                band = res[n][s]["band"]
                later = {f: d for f, d in dets.items() if f > band["warmup_frames"]}
                gl = keep_rows(gt_all, np.isin(gt_all.frames, list(later)))
                fl = figures(gl, later)
                band["after_warmup"] = {"frames": len(later), "Rcll@0.25": round(fl["Rcll@0.25"], 3),
                                        "Prcn@0.25": round(fl["Prcn@0.25"], 3)}
                row[s]["auto_band"] = band
        rows[n] = row
    ref = rows[names[0]]["detect_p50_ms"]
    for r in rows.values():
        r["cost_vs_640"] = round(r["detect_p50_ms"] / ref, 3)
    result = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, onnxruntime CPU, 2 threads",
              "command": "python bench/detector_recall.py " + " ".join(sys.argv[1:]),
              "load_average_before": [round(x, 2) for x in load_before],
              "load_average_after": [round(x, 2) for x in os.getloadavg()], "wall_s": round(wall, 1),
              "reference": names[0], "bands": {"1.25x": BAND_125, "1.0x": BAND_100},
              "calibration": "INT8: bus.jpg, zidane.jpg and vtest.avi frames 25, 75, ..., 775 (video index)",
              "settings": rows}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seqs = {s: [(f, None) for f in res[names[0]][s]["dets"]] for s in seqs}   # the scored frames
    (out / "detector_recall.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "detector_recall.md").write_text(report(result, seqs) + "\n")
    plot(rows, out / "detector_recall.png")
    print(report(result, seqs))


def report(result: dict, seqs: dict) -> str:
    calib = {f + 1 for f in range(25, 795, 50)}
    overlap = len(calib & {f for f, _ in seqs["PETS09-S2L1"]})
    lines = ["# Detector recall vs cost", "",
             f"machine: {result['machine']}; command: `{result['command']}`; load average before / after "
             f"{result['load_average_before']} / {result['load_average_after']} (shared machine: costs are "
             f"ratios measured side by side on the same frames in one run, not absolute figures)", "",
             f"frames: PETS09-S2L1 {len(seqs['PETS09-S2L1'])}, TUD-Campus {len(seqs['TUD-Campus'])}; INT8 "
             f"calibrated on bus.jpg, zidane.jpg and 16 vtest.avi frames ({overlap} of them among the PETS "
             "frames scored here; TUD-Campus is not in the calibration set)", "",
             "| setting | cost vs 640 | detect p50 ms (this run) | PETS Rcll@P>=0.9 (score) | PETS Rcll / Prcn @0.25 "
             "| PETS @0.1 | PETS @0.6 | PETS AP50 | TUD Rcll@P>=0.9 (score) | TUD Rcll / Prcn @0.25 | TUD @0.1 "
             "| TUD AP50 |", "|---" * 12 + "|"]
    for n, r in result["settings"].items():
        p, t = r["PETS09-S2L1"], r["TUD-Campus"]
        lines.append(f"| {n} | {r['cost_vs_640']} | {r['detect_p50_ms']} | {p['Rcll@P90']} ({p['score@P90']}) | "
                     f"{p['Rcll@0.25']} / {p['Prcn@0.25']} | {p['Rcll@0.1']} / {p['Prcn@0.1']} | "
                     f"{p['Rcll@0.6']} / {p['Prcn@0.6']} | {p['AP50']} | {t['Rcll@P90']} ({t['score@P90']}) | "
                     f"{t['Rcll@0.25']} / {t['Prcn@0.25']} | {t['Rcll@0.1']} / {t['Prcn@0.1']} | {t['AP50']} |")
    autos = [(n, s, r[s]["auto_band"]) for n, r in result["settings"].items() for s in r if
             isinstance(r[s], dict) and "auto_band" in r[s]]
    if autos:
        lines += ["", "Auto band placement (from the full pass's own people over every frame, in order; no gt):", "",
                  "| setting | sequence | band rows at the end (fraction of height) | placements | after warm-up "
                  "(frames > warm-up): Rcll / Prcn @0.25 | last placement |", "|---" * 6 + "|"]
        for n, s, b in autos:
            aw = b["after_warmup"]
            lines.append(f"| {n} | {s} | {b['rows'] or 'off'} | {b['placements']} | {aw['Rcll@0.25']} / "
                         f"{aw['Prcn@0.25']} ({aw['frames']} frames) | {b['why']} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
