"""MOT evaluation: run a tracker over MOT15 sequences (or take a result file) and score it.

Scores come from the reference libraries: motmetrics (MOTA, MOTP, IDF1, IDs, FP, FN, MT,
ML, Rcll, Prcn, ... with IoU distance at most 0.5, exactly as motmetrics'
``test_motchallenge_files``) and TrackEval (HOTA; and its CLEAR code, which reproduces the
MOT devkit that SORT's and other papers' tables were made with, under ``"devkit"``).

Trackers that count time in seconds (``depth_sort``'s ``max_age_s``) need the sequence's
frame rate: ``frameRate`` of ``<seq_dir>/seqinfo.ini`` (MOT Challenge layout), else ``fps``;
with neither, frames carry no clock and such trackers assume their ``frame_period_s``.

Ground truth is read as the MOT devkit and TrackEval read MOT15's (``mot_io.read_gt``):
rows flagged 0 in column 7 are dropped (a box on one is a false positive), and result rows
after the last ground-truth frame are cut (the devkit's "clip result to gtMaxFrame").

``tracker="file"`` scores existing result files instead of running a tracker: the file for
sequence ``NAME`` is ``result_files[NAME]`` (or ``result_files[seq_dir]``) when given, else
``<seq_dir>/reference_result.txt``.
"""
from __future__ import annotations

import configparser
import dataclasses
import os
from typing import Optional

import numpy as np

from edge_app.tracking import make_tracker
from edge_app.tracking.mot_io import (MotTable, detections_per_frame, keep_rows, read_gt, read_mot,
                                      tracks_to_table)
from edge_app.tracking.settings import TrackingSettings
from edge_app.types import Frame

if not hasattr(np, "asfarray"):
    # motmetrics 1.4.0 (the newest release) still calls np.asfarray, removed in NumPy 2.
    np.asfarray = lambda a, dtype=float: np.asarray(a, dtype=dtype)  # noqa: E731

IOU_MATCH = 0.5  # IoU needed for a true positive (MOT Challenge, motmetrics' distth)
DEFAULT_RESULT_NAME = "reference_result.txt"
RATIO_KEYS = ("MOTA", "IDF1", "IDP", "IDR", "Rcll", "Prcn", "HOTA", "DetA", "AssA", "LocA")
COUNT_KEYS = ("IDs", "FP", "FN", "MT", "PT", "ML", "FM", "GT")
TABLE_KEYS = ("MOTA", "IDF1", "HOTA", "IDs", "FP", "FN", "MT", "ML", "Rcll", "Prcn", "MOTP_IoU_pct")
# motmetrics' metric names -> the names of the issue / MOT Challenge tables.
# MOTP as the MOT devkit and the papers report it: mean IoU of the matched pairs, in %
# (higher is better); motmetrics' "motp" is the mean distance 1 - IoU (lower is better).
MOTP_KEY = "MOTP_IoU_pct"
_MM_NAMES = {"mota": "MOTA", "motp": MOTP_KEY, "idf1": "IDF1", "idp": "IDP", "idr": "IDR",
             "recall": "Rcll", "precision": "Prcn", "num_switches": "IDs",
             "num_false_positives": "FP", "num_misses": "FN", "mostly_tracked": "MT",
             "partially_tracked": "PT", "mostly_lost": "ML", "num_fragmentations": "FM",
             "num_unique_objects": "GT"}


@dataclasses.dataclass
class Sequence:
    name: str
    gt: MotTable
    result: MotTable
    n_frames: int


def sequence_frame_rate(seq_dir: str, fps: Optional[float] = None) -> Optional[float]:
    """``frameRate`` from ``seq_dir/seqinfo.ini`` when present, else ``fps`` (may be None)."""
    if fps is not None and not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    ini = os.path.join(seq_dir, "seqinfo.ini")
    if os.path.exists(ini):
        parser = configparser.ConfigParser()
        parser.read(ini)
        try:
            rate = parser.getfloat("Sequence", "frameRate")
        except (configparser.Error, ValueError) as e:
            raise ValueError(f"{ini}: [Sequence] frameRate: {e}") from e
        if not rate > 0:
            raise ValueError(f"{ini}: [Sequence] frameRate must be positive, got {rate}")
        return rate
    return fps


def run_tracker_on_sequence(seq_dir: str, settings: TrackingSettings,
                            fps: Optional[float] = None) -> tuple[MotTable, int]:
    """Run ``make_tracker(settings)`` over ``seq_dir/det/det.txt``; returns ``(result, n_frames)``.
    Frames carry the time ``frame / rate`` when the rate is known (see the module doc)."""
    det = read_mot(os.path.join(seq_dir, "det", "det.txt"))
    gt_path = os.path.join(seq_dir, "gt", "gt.txt")
    n_frames = max(det.last_frame, read_gt(gt_path).last_frame if os.path.exists(gt_path) else 0)
    rate = sequence_frame_rate(seq_dir, fps)
    tracker = make_tracker(settings)
    per_frame = []
    for d in detections_per_frame(det, n_frames):
        frame = None if rate is None else Frame(index=d.frame_index, t=d.frame_index / rate, bgr=None)
        per_frame.append((d.frame_index, tracker.update(d, frame)))
    return tracks_to_table(per_frame), n_frames


def _result_path(seq_dir: str, result_files: Optional[dict]) -> str:
    name = os.path.basename(os.path.normpath(seq_dir))
    if result_files:
        for key in (name, seq_dir):
            if key in result_files:
                return result_files[key]
    return os.path.join(seq_dir, DEFAULT_RESULT_NAME)


def load_sequences(seq_dirs: list[str], tracker: str, settings: TrackingSettings,
                   result_files: Optional[dict] = None, fps: Optional[float] = None) -> list[Sequence]:
    from edge_app.progress import progress

    seqs = []
    for d in progress(seq_dirs, desc=f"eval mot {tracker}", unit="seq"):
        name = os.path.basename(os.path.normpath(d))
        gt_path = os.path.join(d, "gt", "gt.txt")
        if not os.path.exists(gt_path):
            raise FileNotFoundError(f"{d}: no ground truth at {gt_path}")
        gt = read_gt(gt_path)
        if tracker == "file":
            result = read_mot(_result_path(d, result_files))
        else:
            result, _ = run_tracker_on_sequence(d, dataclasses.replace(settings, tracker=tracker), fps)
        seqs.append(scored_sequence(name, gt, result))
    return seqs


def scored_sequence(name: str, gt: MotTable, result: MotTable) -> Sequence:
    """A sequence as the devkit scores it: ``gt`` from ``read_gt``; result rows after the last
    ground-truth frame cut; every frame up to there scored."""
    if len(gt):
        result = keep_rows(result, result.frames <= gt.last_frame)
    return Sequence(name, gt, result, max(gt.last_frame, result.last_frame))


# --------------------------------------------------------------------------- motmetrics

def _frame_of(table: MotTable):
    import pandas as pd
    idx = pd.MultiIndex.from_arrays([table.frames, table.ids], names=["FrameId", "Id"])
    return pd.DataFrame({"X": table.tlwh[:, 0], "Y": table.tlwh[:, 1], "Width": table.tlwh[:, 2],
                         "Height": table.tlwh[:, 3], "Confidence": table.scores}, index=idx)


def motmetrics_figures(seqs: list[Sequence]) -> dict:
    """motmetrics' MOT Challenge metrics per sequence and ``OVERALL``."""
    import motmetrics as mm
    accs = [mm.utils.compare_to_groundtruth(_frame_of(s.gt), _frame_of(s.result), "iou", distth=IOU_MATCH)
            for s in seqs]
    names = [s.name for s in seqs]
    mh = mm.metrics.create()
    summary = mh.compute_many(accs, metrics=list(_MM_NAMES), names=names, generate_overall=True)
    out = {}
    for row_name, row in summary.iterrows():
        out["OVERALL" if row_name == "OVERALL" else row_name] = {
            _MM_NAMES[k]: (100.0 * (1.0 - row[k]) if k == "motp" else row[k]) for k in _MM_NAMES}
    return out


# --------------------------------------------------------------------------- TrackEval

def _trackeval_data(s: Sequence) -> dict:
    """One sequence in TrackEval's preprocessed form (MOT15: no distractor classes; zero-flagged
    gt rows are already gone, see ``read_gt``; ids relabelled to be contiguous)."""
    from trackeval.datasets._base_dataset import _BaseDataset
    gt_frames, gt_ids, gt_boxes = s.gt.frames, s.gt.ids, s.gt.tlwh
    tr = s.result
    gt_map = {v: i for i, v in enumerate(np.unique(gt_ids))}
    tr_map = {v: i for i, v in enumerate(np.unique(tr.ids))}
    data = {"gt_ids": [], "tracker_ids": [], "similarity_scores": [], "num_timesteps": s.n_frames}
    for f in range(1, s.n_frames + 1):
        g = gt_frames == f
        t = tr.frames == f
        data["gt_ids"].append(np.array([gt_map[v] for v in gt_ids[g]], dtype=int))
        data["tracker_ids"].append(np.array([tr_map[v] for v in tr.ids[t]], dtype=int))
        data["similarity_scores"].append(
            _BaseDataset._calculate_box_ious(gt_boxes[g], tr.tlwh[t], box_format="xywh"))
    data["num_gt_dets"] = len(s.gt)
    data["num_tracker_dets"] = len(tr)
    data["num_gt_ids"] = len(gt_map)
    data["num_tracker_ids"] = len(tr_map)
    data["seq"] = s.name
    return data


def trackeval_figures(seqs: list[Sequence]) -> dict:
    """TrackEval's HOTA (mean over IoU thresholds) and CLEAR (MOT devkit) figures."""
    from trackeval.metrics import CLEAR, HOTA
    hota, clear = HOTA(), CLEAR({"THRESHOLD": IOU_MATCH, "PRINT_CONFIG": False})
    per_hota, per_clear = {}, {}
    for s in seqs:
        data = _trackeval_data(s)
        per_hota[s.name] = hota.eval_sequence(data)
        per_clear[s.name] = clear.eval_sequence(data)
    per_hota["OVERALL"] = hota.combine_sequences(per_hota)
    per_clear["OVERALL"] = clear.combine_sequences({k: v for k, v in per_clear.items()})
    out = {}
    for name in per_hota:
        h, c = per_hota[name], per_clear[name]
        out[name] = {
            "HOTA": float(np.mean(h["HOTA"])), "DetA": float(np.mean(h["DetA"])),
            "AssA": float(np.mean(h["AssA"])), "LocA": float(np.mean(h["LocA"])),
            "devkit": {"MOTA": float(c["MOTA"]), MOTP_KEY: 100.0 * float(c["MOTP"]), "IDs": int(c["IDSW"]),
                       "FP": int(c["CLR_FP"]), "FN": int(c["CLR_FN"]), "MT": int(c["MT"]),
                       "PT": int(c["PT"]), "ML": int(c["ML"]), "FM": int(c["Frag"]),
                       "Rcll": float(c["CLR_Re"]), "Prcn": float(c["CLR_Pr"])},
        }
    return out


def hota_results(seqs: list[Sequence]) -> dict:
    """TrackEval's raw HOTA result per sequence (for pooling subsets with ``pooled_hota``)."""
    from trackeval.metrics import HOTA
    hota = HOTA()
    return {s.name: hota.eval_sequence(_trackeval_data(s)) for s in seqs}


def pooled_hota(results: dict, names) -> float:
    """HOTA of the sequences ``names`` pooled as TrackEval's OVERALL pools them."""
    from trackeval.metrics import HOTA
    return float(np.mean(HOTA().combine_sequences({n: results[n] for n in names})["HOTA"]))


# --------------------------------------------------------------------------- public API

def _clean(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out[k] = _clean(v)
        elif k in COUNT_KEYS:
            out[k] = int(v)
        else:
            out[k] = float(v)
    return out


def score_sequences(seqs: list[Sequence]) -> dict:
    """motmetrics + TrackEval figures: ``{"per_sequence": {name: {...}}, "OVERALL": {...}}``."""
    mm_fig = motmetrics_figures(seqs)
    te_fig = trackeval_figures(seqs)
    merged = {name: _clean({**mm_fig[name], **te_fig[name]}) for name in mm_fig}
    overall = merged.pop("OVERALL")
    return {"per_sequence": merged, "OVERALL": overall}


def eval_mot(seq_dirs: list[str], tracker: str, settings: TrackingSettings | None = None,
             result_files: dict | None = None, fps: float | None = None) -> dict:
    """Track (or read results for) each MOT15 sequence folder and score it.

    ``tracker`` is a tracker name (``tracking.tracker`` choices) or ``"file"`` (score
    existing results, see the module doc). Ratios are fractions, counts integers.
    ``fps`` is the frame rate of sequences without a ``seqinfo.ini``. Nothing is written:
    the caller writes the figures (and, from ``load_sequences``, the result tables).
    """
    settings = settings or TrackingSettings()
    figures = score_sequences(load_sequences(seq_dirs, tracker, settings, result_files, fps))
    figures["tracker"] = tracker
    return figures


def format_mot_table(figures: dict, keys: tuple = TABLE_KEYS) -> str:
    """A fixed-width text table: one row per sequence and OVERALL."""
    rows = list(figures["per_sequence"].items()) + [("OVERALL", figures["OVERALL"])]
    width = max(len(n) for n, _ in rows)
    head = f"{'sequence':<{width}}  " + "  ".join(f"{k:>6}" for k in keys)
    lines = [head]
    for name, fig in rows:
        cells = [f"{fig[k]:6d}" if k in COUNT_KEYS else f"{fig[k]:6.3f}" for k in keys]
        lines.append(f"{name:<{width}}  " + "  ".join(cells))
    return "\n".join(lines)
