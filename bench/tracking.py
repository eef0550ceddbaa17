"""Person trackers on the nine MOT15 training sequences given in ../shared/data/mot15 (their
shipped Faster R-CNN det.txt): accuracy and speed, ours beside SORT's reference code and
boxmot's ByteTrack, OC-SORT and BoT-SORT (re-ID off), all fed the same detections in the
same process.

boxmot is AGPL and a bench-only extra: it lives in its own venv, never in .venv::

    python3.11 -m venv .venv-bench
    .venv-bench/bin/pip install boxmot "torch==2.13.0"      # one command: torch pinned with it
    .venv-bench/bin/pip install "motmetrics==1.4.0" "trackeval==1.3.0" xmltodict
    PYTHONPATH=. .venv-bench/bin/python bench/tracking.py  # with boxmot columns
    .venv/bin/python bench/tracking.py                          # ours (and SORT's code) only

SORT's reference code (GPL) is never committed: its ``Sort`` class and helpers, from
``sort.py`` of github.com/abewley/sort, are fetched at bench time into ``bench/.ref/sort.py``
(ignored by git); without that file its column is skipped with a note. Its display-only
imports (matplotlib's TkAgg, skimage) are given empty stand-ins; it runs unchanged
(filterpy, lap from the bench venv).

Every tracker is advanced frame by frame, all of them in the same loop (the order rotates
each frame), timing ``update()`` alone with ``perf_counter`` (garbage collection paused
during a pass, as timeit does). Figures: motmetrics (MOTA, IDF1, IDs, FP, FN) and TrackEval
(HOTA; its CLEAR = the MOT devkit under ``devkit_*``) through ``edge_app.eval.mot``, with the
ground truth read as the devkit reads it (``read_gt``: rows flagged 0 dropped). Each
sequence runs on its own clock (``seqinfo.ini`` frameRate: 7 to 30 fps): our trackers get
each frame's time (``depth_sort``/``bytetrack`` count seconds), boxmot's ByteTrack and
BoT-SORT are told that ``frame_rate`` (they scale their track buffer by it). Our trackers
run with the defaults of ``edge_app/tracking/settings.py`` (the papers' values); boxmot's
with its defaults, re-ID and BoT-SORT's camera-motion compensation off (no images here).
boxmot ids start at 0: we add 1.

A second, accuracy-only pass runs the two TUD sequences at the robot's rate: each
subsampled to 5 Hz (every 5th frame), once per phase (offsets 0-4), so 10 short sequences;
frames carry t = k / 5 s and boxmot's ByteTrack/BoT-SORT are told ``frame_rate=5``.
Beside the defaults, ours also run with each profile of ``PROFILES`` (``bytetrack-mot15``:
the setting leave-one-sequence-out chose on these nine, so in-sample here; the goals quote the
held-out figure of bench/results/tune_trackers-grid5.json beside it).
Writes ``bench/results/tracking.json`` and ``bench/results/tracking.md``.
"""
from __future__ import annotations

import argparse
import configparser
import dataclasses
import functools
import importlib.util
import types
import gc
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from edge_app.eval.mot import score_sequences, scored_sequence  # noqa: E402
from edge_app.tracking import make_tracker  # noqa: E402
from edge_app.tracking.mot_io import MotTable, detections_per_frame, keep_rows, read_gt, read_mot  # noqa: E402
from edge_app.tracking.settings import TrackingSettings  # noqa: E402
from edge_app.types import Frame  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "mot15"
SEQUENCES = ["ADL-Rundle-6", "ETH-Bahnhof", "ETH-Sunnyday", "KITTI-13", "KITTI-17", "PETS09-S2L1",
             "TUD-Campus", "TUD-Stadtmitte", "Venice-2"]     # the nine given (data README)
ROBOT_SEQUENCES = ["TUD-Campus", "TUD-Stadtmitte"]           # 25 fps: every 5th frame is 5 Hz
ROBOT_RATE = 5.0                    # the main loop's rate: the second pass subsamples to it
OURS = ["sort", "bytetrack", "depth_sort", "appearance"]
SORT_REF = "sort-reference"
SORT_REF_FILE = ROOT / "bench" / ".ref" / "sort.py"        # fetched at bench time, ignored by git
# SORT's README (MOT devkit, these det.txt): MOTA, FP, FN, IDs; the issue asks MOTA within 0.5
# points and IDs within 3.
SORT_PUBLISHED = {"TUD-Campus": (0.627, 15, 113, 6), "ETH-Sunnyday": (0.591, 319, 418, 22),
                  "KITTI-17": (0.602, 38, 225, 9), "Venice-2": (0.186, 1650, 4109, 57)}
# Ours with a profile's tracking section (a row beside the defaults): the setting chosen by
# leave-one-sequence-out on these nine (bench/tune_trackers.py --grid 5), so its figure here is
# in-sample; the held-out figure is the grid's (read from its results, in the goals).
PROFILES = {"bytetrack-mot15": ROOT / "config" / "profiles" / "bytetrack-mot15.yaml"}
HELD_OUT = ROOT / "bench" / "results" / "tune_trackers-grid5.json"
# Which boxmot tracker implements the same algorithm as ours (for the speed ratio).
SAME_ALGORITHM = {"bytetrack": "boxmot-bytetrack"}
FIGURES = ("MOTA", "IDF1", "HOTA", "IDs", "FP", "FN")
HOTA_MARGIN = 0.01                  # issue 14: our best beats boxmot's best by at least this


def seq_info(seq: str) -> tuple[float, tuple]:
    """(frame rate, image shape) from the sequence's seqinfo.ini."""
    p = configparser.ConfigParser()
    p.read(DATA / seq / "seqinfo.ini")
    s = p["Sequence"]
    return float(s["frameRate"]), (int(s["imHeight"]), int(s["imWidth"]), 3)


class OurTracker:
    def __init__(self, name, frame_rate, settings: TrackingSettings | None = None, label: str | None = None):
        self.name = label or name
        self.frame_rate = frame_rate
        self.tracker = make_tracker(dataclasses.replace(settings or TrackingSettings(), tracker=name))

    def step(self, det, image):
        frame = Frame(index=det.frame_index, t=det.frame_index / self.frame_rate, bgr=None)  # no images
        out = self.tracker.update(det, frame)
        return [(t.id, t.box, t.score) for t in out]


@functools.cache
def _sort_reference():
    """SORT's reference module from bench/.ref/sort.py, or None (with a note, once)."""
    if not SORT_REF_FILE.exists():
        print(f"note: {SORT_REF_FILE} is missing: SORT's reference column is skipped (fetch sort.py "
              "of github.com/abewley/sort there; it is never committed)")
        return None
    for name in ("matplotlib", "matplotlib.pyplot", "matplotlib.patches", "skimage", "skimage.io"):
        sys.modules.setdefault(name, types.ModuleType(name))   # display only: never used here
    sys.modules["matplotlib"].use = getattr(sys.modules["matplotlib"], "use", lambda *a, **k: None)
    sys.modules["skimage"].io = sys.modules["skimage.io"]
    try:
        spec = importlib.util.spec_from_file_location("sort_reference", SORT_REF_FILE)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except ImportError as e:
        print(f"note: SORT's reference code does not import here ({e}); its column is skipped")
        return None
    return module


class SortReference:
    name = SORT_REF

    def __init__(self, module):
        module.KalmanBoxTracker.count = 0     # its ids are a class counter: restart per sequence
        self.tracker = module.Sort()          # its defaults: max_age 1, min_hits 3, IoU 0.3

    def step(self, det, image):
        dets = np.concatenate([det.boxes, det.scores[:, None]], axis=1).astype(np.float64)
        out = self.tracker.update(dets.reshape(-1, 5))
        return [(int(r[4]), r[:4], 1.0) for r in out]


class BoxmotTracker:
    def __init__(self, name, cls, kwargs):
        self.name = name
        self.tracker = cls(**kwargs)

    def step(self, det, image):
        arr = np.concatenate([det.boxes, det.scores[:, None], np.zeros((len(det), 1), np.float32)], axis=1)
        out = self.tracker.update(arr.astype(np.float32), image)
        return [(int(r[4]) + 1, r[:4], float(r[5])) for r in np.asarray(out).reshape(-1, 8)]


@functools.cache
def _boxmot():
    """The boxmot module, or None (with a note, once)."""
    try:
        import boxmot
    except ImportError as e:
        print(f"note: boxmot is not importable here ({e}); run under .venv-bench for its columns "
              "(setup commands at the top of this file)")
        return None
    import logging
    from boxmot.utils import logger  # it logs every tracker's configuration at INFO
    logger.setLevel(logging.WARNING)
    return boxmot


def boxmot_factories(frame_rate: float):
    boxmot = _boxmot()
    if boxmot is None:
        return {}, None
    from boxmot import BotSort, ByteTrack, OcSort
    return {
        # frame_rate: both scale their track buffer by frame_rate / 30, as ours by the clock
        "boxmot-bytetrack": (ByteTrack, {"frame_rate": int(frame_rate)}),
        "boxmot-ocsort": (OcSort, {}),
        "boxmot-botsort": (BotSort, {"use_embeddings": False, "use_cmc": False, "frame_rate": int(frame_rate)}),
    }, boxmot.__version__


def keep_frames(table: MotTable, last: int) -> MotTable:
    """Rows of frames 1..last."""
    return keep_rows(table, table.frames <= last)


def subsampled(table: MotTable, step: int, phase: int) -> MotTable:
    """Rows of frames ``phase + 1, phase + 1 + step, ...``, renumbered 1, 2, ..."""
    keep = (table.frames - 1) % step == phase
    return MotTable((table.frames[keep] - 1 - phase) // step + 1, table.ids[keep], table.tlwh[keep],
                    table.scores[keep])


def load_sequences(names=SEQUENCES, step: int = 1) -> list[tuple]:
    """``(name, detections, ground truth, frame rate, image shape)`` per sequence, or per phase
    of each taken every ``step``-th frame (frames renumbered; the rate divided by ``step``)."""
    out = []
    for seq in names:
        det = read_mot(str(DATA / seq / "det" / "det.txt"))
        gt = read_gt(str(DATA / seq / "gt" / "gt.txt"))
        rate, shape = seq_info(seq)
        if step == 1:
            out.append((seq, det, gt, rate, shape))
        else:
            out += [(f"{seq}@{phase}", subsampled(det, step, phase), subsampled(gt, step, phase),
                     rate / step, shape) for phase in range(step)]
    return out


def profile_factories(frame_rate: float) -> dict:
    """``{label: make_tracker}`` of ours configured by each of ``PROFILES``."""
    from edge_app.config import load_config
    made = {}
    for label, path in PROFILES.items():
        tr = load_config(str(path)).tracking
        made[label] = lambda t=tr, lb=label: OurTracker(t.tracker, frame_rate, t, label=lb)
    return made


def tracker_factories(frame_rate: float, with_reference: bool = True, settings: TrackingSettings | None = None,
                      profiles: bool = False):
    """``({name: make_tracker}, boxmot version or None)`` for trackers fed frames at ``frame_rate``;
    ours configured from ``settings`` (default: the library defaults), and with ``profiles``
    also ours configured by each of ``PROFILES``."""
    made = {name: (lambda n=name: OurTracker(n, frame_rate, settings)) for name in OURS}
    if profiles:
        made |= profile_factories(frame_rate)
    ref = _sort_reference() if with_reference else None
    if ref is not None:
        made[SORT_REF] = lambda m=ref: SortReference(m)
    theirs, version = boxmot_factories(frame_rate)
    for name, (cls, kw) in theirs.items():
        made[name] = lambda n=name, c=cls, k=kw: BoxmotTracker(n, c, k)
    return made, version


def run_all(repeats: int, sequences, with_reference: bool = True):
    """Advance every tracker over every sequence (each on its own clock); returns results and
    per-frame times (ms)."""
    results, times = {}, {}
    n_dets = []
    for seq, det_table, gt, rate, shape in sequences:
        factories, _ = tracker_factories(rate, with_reference, profiles=True)
        image = np.zeros(shape, np.uint8)
        for name in factories:
            results.setdefault(name, {})
            times.setdefault(name, [])
        n_frames = max(det_table.last_frame, gt.last_frame)
        frames = detections_per_frame(det_table, n_frames)
        for rep in range(repeats):
            trackers = [make() for make in factories.values()]
            rows = {t.name: [] for t in trackers}
            gc.collect()
            gc.disable()  # as timeit does: a collection would land on whichever tracker runs then
            for k, det in enumerate(frames):
                if rep == 0:
                    n_dets.append(len(det))
                order = trackers[k % len(trackers):] + trackers[:k % len(trackers)]
                for t in order:
                    t0 = time.perf_counter()
                    out = t.step(det, image)
                    dt = (time.perf_counter() - t0) * 1e3
                    times[t.name].append(dt)
                    rows[t.name] += [(det.frame_index, i, b, s) for i, b, s in out]
            gc.enable()
            if rep == 0:
                for name, r in rows.items():
                    results[name][seq] = scored_sequence(seq, gt, _table(r))
    return results, times, n_dets


def _table(rows) -> MotTable:
    frames = np.array([r[0] for r in rows], dtype=np.int64)
    ids = np.array([r[1] for r in rows], dtype=np.int64)
    xyxy = np.array([np.asarray(r[2], float) for r in rows]).reshape(-1, 4)
    tlwh = np.c_[xyxy[:, :2], xyxy[:, 2:] - xyxy[:, :2]]
    return MotTable(frames, ids, tlwh, np.array([r[3] for r in rows], dtype=np.float64))


def summarise(results, times):
    table = {}
    for name, seqs in results.items():
        fig = score_sequences(list(seqs.values()))
        t = np.asarray(times[name])
        table[name] = {
            "per_sequence": {s: {k: fig["per_sequence"][s][k] for k in FIGURES} |
                             {"devkit_MOTA": fig["per_sequence"][s]["devkit"]["MOTA"],
                              "devkit_IDs": fig["per_sequence"][s]["devkit"]["IDs"],
                              "devkit_FP": fig["per_sequence"][s]["devkit"]["FP"],
                              "devkit_FN": fig["per_sequence"][s]["devkit"]["FN"]}
                             for s in seqs},
            "OVERALL": {k: fig["OVERALL"][k] for k in FIGURES},
            "update_ms": {"mean": float(t.mean()), "p50": float(np.median(t)),
                          "p95": float(np.percentile(t, 95)), "n": int(t.size)},
        }
    return table


def published_check(row: dict, seq: str) -> dict:
    mota, fp, fn, ids = SORT_PUBLISHED[seq]
    return {"devkit_MOTA": row["devkit_MOTA"], "devkit_IDs": row["devkit_IDs"], "devkit_FP": row["devkit_FP"],
            "devkit_FN": row["devkit_FN"], "published": {"MOTA": mota, "FP": fp, "FN": fn, "IDs": ids},
            "MOTA_within_0.5_points": bool(abs(row["devkit_MOTA"] - mota) * 100 <= 0.5),
            "IDs_within_3": bool(abs(row["devkit_IDs"] - ids) <= 3)}


def held_out_figure():
    """The grid-5 leave-one-sequence-out result of bytetrack (None before that grid is run)."""
    if not HELD_OUT.exists():
        return None
    bt = json.loads(HELD_OUT.read_text())["trackers"]["bytetrack"]
    return {"source": str(HELD_OUT.relative_to(ROOT)), "HOTA": bt["loso_pooled_hota"],
            "times_chosen": bt["times_chosen"]}


def goals(table):
    ours = {k: v for k, v in table.items() if k in OURS}
    theirs = {k: v for k, v in table.items() if k.startswith("boxmot-")}
    out = {}
    best_ours = max(ours, key=lambda k: ours[k]["OVERALL"]["HOTA"])
    out["best_ours"] = {"tracker": best_ours, "HOTA": ours[best_ours]["OVERALL"]["HOTA"]}
    for label in PROFILES:
        if label in table:
            out[f"{label}_in_sample"] = {"HOTA": table[label]["OVERALL"]["HOTA"]}
    held = held_out_figure()
    if held is not None:
        out["bytetrack_held_out"] = held
    if theirs:
        best_theirs = max(theirs, key=lambda k: theirs[k]["OVERALL"]["HOTA"])
        out["best_boxmot"] = {"tracker": best_theirs, "HOTA": theirs[best_theirs]["OVERALL"]["HOTA"]}
        margin = out["best_ours"]["HOTA"] - out["best_boxmot"]["HOTA"]
        out["hota_margin_over_best_boxmot"] = margin
        out["beats_best_boxmot_by_0.01"] = bool(margin >= HOTA_MARGIN)
        if held is not None:
            m = held["HOTA"] - out["best_boxmot"]["HOTA"]
            out["held_out_margin_over_best_boxmot"] = m
            out["held_out_beats_best_boxmot_by_0.01"] = bool(m >= HOTA_MARGIN)
        out["speed_vs_same_algorithm"] = {}
        for mine, other in SAME_ALGORITHM.items():
            if mine in ours and other in theirs:
                r = ours[mine]["update_ms"]["mean"] / theirs[other]["update_ms"]["mean"]
                out["speed_vs_same_algorithm"][f"{mine}/{other}"] = {"ratio": r, "at_most_half": bool(r <= 0.5)}
    for name in ("sort", SORT_REF):
        if name in table:
            out[f"{name}_vs_published"] = {seq: published_check(table[name]["per_sequence"][seq], seq)
                                           for seq in SORT_PUBLISHED if seq in table[name]["per_sequence"]}
    if "sort" in table and SORT_REF in table:
        a, b = table["sort"], table[SORT_REF]
        out["sort_vs_reference_code"] = {
            "OVERALL_HOTA": [a["OVERALL"]["HOTA"], b["OVERALL"]["HOTA"]],
            "sequences_with_identical_figures": [s for s in a["per_sequence"]
                                                 if a["per_sequence"][s] == b["per_sequence"][s]],
            "update_ms_ratio": a["update_ms"]["mean"] / b["update_ms"]["mean"]}
    return out


def _row(name, seq, f) -> str:
    return (f"| {name} | {seq} | {f['MOTA']:.3f} | {f['IDF1']:.3f} | {f['HOTA']:.3f} | "
            f"{f['IDs']} | {f['FP']} | {f['FN']} |")


def markdown(table, robot_rate, meta, g) -> str:
    lines = ["# Person tracking on nine MOT15 training sequences (shipped Faster R-CNN det.txt)", "",
             f"{meta['when']} · {meta['machine']} · load {meta['load']} · Python {meta['python']} · "
             f"boxmot {meta['boxmot']} · SORT reference code: {meta['sort_reference']} · "
             f"{meta['mean_dets_per_frame']:.1f} detections/frame · update() timed over "
             f"{meta['repeats']} passes, all trackers interleaved frame by frame in one process. "
             "Ground truth as the MOT devkit reads it (rows flagged 0 dropped).", "",
             "OVERALL (all nine sequences pooled):", "",
             "| tracker | | MOTA | IDF1 | HOTA | IDs | FP | FN |", "|---|---|---|---|---|---|---|---|"]
    for name, v in table.items():
        lines.append(_row(name, "OVERALL", v["OVERALL"]))
    lines += ["", "HOTA per sequence:", "",
              "| tracker | " + " | ".join(SEQUENCES) + " |", "|---|" + "---|" * len(SEQUENCES)]
    for name, v in table.items():
        lines.append(f"| {name} | " + " | ".join(f"{v['per_sequence'][s]['HOTA']:.3f}" for s in SEQUENCES) + " |")
    lines += ["", "Per sequence:", "", "| tracker | sequence | MOTA | IDF1 | HOTA | IDs | FP | FN |",
              "|---|---|---|---|---|---|---|---|"]
    for seq in SEQUENCES:
        for name, v in table.items():
            lines.append(_row(name, seq, v["per_sequence"][seq]))
    lines += ["", f"At {ROBOT_RATE:g} Hz (TUD-Campus and TUD-Stadtmitte every 5th frame, all phases: "
              f"{meta['robot_rate_sequences']} sequences), OVERALL:", "",
              "| tracker | MOTA | IDF1 | HOTA | IDs | FP | FN |", "|---|---|---|---|---|---|---|"]
    for name, f in robot_rate.items():
        lines.append(f"| {name} | {f['MOTA']:.3f} | {f['IDF1']:.3f} | {f['HOTA']:.3f} | {f['IDs']} | "
                     f"{f['FP']} | {f['FN']} |")
    lines += ["", "| tracker | update() mean ms | p50 | p95 |", "|---|---|---|---|"]
    for name, v in table.items():
        u = v["update_ms"]
        lines.append(f"| {name} | {u['mean']:.3f} | {u['p50']:.3f} | {u['p95']:.3f} |")
    lines += ["", "Goals:", "", "```", json.dumps(g, indent=2), "```", ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1, help="timing passes over the sequences")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    args = ap.parse_args(argv)
    results, times, n_dets = run_all(args.repeats, load_sequences())
    table = summarise(results, times)
    g = goals(table)
    robot_sequences = load_sequences(ROBOT_SEQUENCES, int(seq_info(ROBOT_SEQUENCES[0])[0] / ROBOT_RATE))
    slow_results, _, _ = run_all(1, robot_sequences)
    robot_rate = {}
    for name, seqs in slow_results.items():
        overall = score_sequences(list(seqs.values()))["OVERALL"]   # once per tracker
        robot_rate[name] = {k: overall[k] for k in FIGURES}
    version = boxmot_factories(25.0)[1]
    meta = {"when": time.strftime("%Y-%m-%d %H:%M"), "machine": f"{platform.machine()} {os.cpu_count()} CPUs",
            "load": "%.1f %.1f %.1f" % os.getloadavg(),
            "python": platform.python_version(), "boxmot": version or "not installed",
            "sort_reference": "bench/.ref/sort.py (abewley/sort)" if _sort_reference() else "missing",
            "mean_dets_per_frame": float(np.mean(n_dets)), "repeats": args.repeats,
            "robot_rate_hz": ROBOT_RATE, "robot_rate_sequences": len(robot_sequences)}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "tracking.json"), "w") as fh:
        json.dump({"meta": meta, "trackers": table, "robot_rate": robot_rate, "goals": g}, fh, indent=2)
    md = markdown(table, robot_rate, meta, g)
    with open(os.path.join(args.out, "tracking.md"), "w") as fh:
        fh.write(md)
    print(md)


if __name__ == "__main__":
    main()
