"""Group evaluation: group P/R/F1 (T = 2/3 and T = 1), group-box P/R vs IoU, CLEAR MOT.

Group criterion (T-DANTE): a detected group matches a true group when at least T of the
members of each are in the other (T = 1: identical membership); precision and recall
count matched groups, pooled over all frames; people alone are not groups.
Group boxes (REGROUP paper, Fig. 5): a detected group box is a true positive at IoU
threshold t when it is assigned one-to-one (Hungarian) to a true group box with IoU >= t.
CLEAR MOT on group tracks comes from motmetrics (IoU distance, at most 0.5); MOTP is
reported as the REGROUP paper and the MOT devkit do, mean IoU of the matches in %
(``MOTP_IoU_pct``, higher is better), not motmetrics' mean 1 - IoU.
"""
from __future__ import annotations

import dataclasses
import os
import time
from typing import Iterable, Optional, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from edge_app.config import Config
from edge_app.groups.detect import components, metric_adjacency
from edge_app.groups.pipeline import GroupPipeline
from edge_app.types import Track
from edge_app.tracking.assignment import iou_matrix as box_iou

if not hasattr(np, "asfarray"):
    # motmetrics 1.4.0 (the newest release) still calls np.asfarray, removed in NumPy 2.
    np.asfarray = lambda a, dtype=float: np.asarray(a, dtype=dtype)  # noqa: E731

CRITERIA = {"23": 2.0 / 3.0, "1": 1.0}
IOU_THRESHOLDS = tuple(round(0.1 * k, 1) for k in range(1, 10))
MOT_IOU = 0.5  # motmetrics' distth: IoU needed for a true positive
FALSE_ID_BASE = 10_000_000  # person ids given to false detections (never in a true group)
METHODS = ("regroup", "regroup-metric", "ncuts", "stsc")
CAMERAS = ("still", "moving", "world")


def groups_match(detected: Iterable[int], true: Iterable[int], threshold: float) -> bool:
    """At least ``threshold`` of each group's members are in the other."""
    d, t = set(detected), set(true)
    inter = len(d & t)
    eps = 1e-9
    return inter >= threshold * len(d) - eps and inter >= threshold * len(t) - eps


def count_group_matches(detected: Sequence[Iterable[int]], truth: Sequence[Iterable[int]],
                        threshold: float) -> int:
    """Number of one-to-one matched (detected, true) pairs under the criterion."""
    if not detected or not truth:
        return 0
    ok = np.array([[groups_match(d, t, threshold) for t in truth] for d in detected], dtype=float)
    rows, cols = linear_sum_assignment(-ok)
    return int(ok[rows, cols].sum())


def count_box_matches(det_boxes: np.ndarray, true_boxes: np.ndarray, threshold: float) -> int:
    """One-to-one matches with IoU >= ``threshold`` (Hungarian on the admissible pairs)."""
    if len(det_boxes) == 0 or len(true_boxes) == 0:
        return 0
    ok = (box_iou(det_boxes, true_boxes) >= threshold).astype(float)
    rows, cols = linear_sum_assignment(-ok)
    return int(ok[rows, cols].sum())


def _prf(tp: int, n_det: int, n_true: int) -> tuple[float, float, float]:
    p = tp / n_det if n_det else 0.0
    r = tp / n_true if n_true else 0.0
    return p, r, (2 * p * r / (p + r) if p + r > 0 else 0.0)


class GroupScores:
    """Pools group and group-box matches over frames."""

    def __init__(self):
        self.n_det = self.n_true = self.frames = 0
        self.tp = {k: 0 for k in CRITERIA}
        self.box_tp = {t: 0 for t in IOU_THRESHOLDS}
        self.box_frames = 0

    def add(self, detected: Sequence[Iterable[int]], truth: Sequence[Iterable[int]],
            det_boxes: Optional[np.ndarray] = None, true_boxes: Optional[np.ndarray] = None):
        self.frames += 1
        self.n_det += len(detected)
        self.n_true += len(truth)
        for k, thr in CRITERIA.items():
            self.tp[k] += count_group_matches(detected, truth, thr)
        if det_boxes is not None and true_boxes is not None:
            self.box_frames += 1
            for t in IOU_THRESHOLDS:
                self.box_tp[t] += count_box_matches(det_boxes, true_boxes, t)

    def figures(self) -> dict:
        out = {"frames": self.frames, "detected_groups": self.n_det, "true_groups": self.n_true}
        for k in CRITERIA:
            p, r, f = _prf(self.tp[k], self.n_det, self.n_true)
            out.update({f"precision_{k}": p, f"recall_{k}": r, f"f1_{k}": f, f"matched_{k}": self.tp[k]})
        if self.box_frames:
            out["box_pr"] = {f"{t:.1f}": dict(zip(("precision", "recall", "f1"),
                                                  _prf(self.box_tp[t], self.n_det, self.n_true)))
                             for t in IOU_THRESHOLDS}
        return out


class GroupMOT:
    """CLEAR MOT / identity metrics of group tracks (motmetrics)."""

    METRICS = {"mota": "MOTA", "motp": "MOTP_IoU_pct", "idf1": "IDF1", "num_switches": "IDs",
               "num_false_positives": "FP", "num_misses": "FN", "mostly_tracked": "MT",
               "mostly_lost": "ML", "num_unique_objects": "GT", "recall": "Rcll", "precision": "Prcn"}

    def __init__(self):
        import motmetrics as mm
        self._mm = mm
        self.acc = mm.MOTAccumulator(auto_id=True)

    def add(self, gt_ids, gt_boxes, hyp_ids, hyp_boxes):
        tlwh = lambda b: np.c_[b[:, :2], b[:, 2:] - b[:, :2]] if len(b) else np.zeros((0, 4))  # noqa: E731
        gt_boxes = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
        hyp_boxes = np.asarray(hyp_boxes, dtype=np.float64).reshape(-1, 4)
        dist = self._mm.distances.iou_matrix(tlwh(gt_boxes), tlwh(hyp_boxes), max_iou=MOT_IOU)
        self.acc.update(list(gt_ids), list(hyp_ids), dist)

    def figures(self) -> dict:
        mh = self._mm.metrics.create()
        summary = mh.compute(self.acc, metrics=list(self.METRICS), name="groups")
        row = summary.iloc[0]
        out = {}
        for k, name in self.METRICS.items():
            v = row[k]
            if k == "motp" and v is not None and np.isfinite(v):
                v = 100.0 * (1.0 - v)  # the paper's MOTP: mean IoU of matches, %, higher is better
            out[name] = None if v is None or (isinstance(v, float) and not np.isfinite(v)) else \
                (int(v) if name in ("IDs", "FP", "FN", "MT", "ML", "GT") else float(v))
        return out


def _union_box(boxes: np.ndarray) -> np.ndarray:
    return np.r_[boxes[:, :2].min(axis=0), boxes[:, 2:].max(axis=0)]


def sim_frame_tracks(f) -> list[Track]:
    """Person tracks for one sim frame with the true ids (false detections get fresh ids)."""
    tracks = []
    for i in range(len(f.boxes)):
        pid = int(f.person_ids[i])
        if pid < 0:
            pid = FALSE_ID_BASE + f.index * 100 + i
        tracks.append(Track(id=pid, box=f.boxes[i].astype(np.float64), score=1.0, det_index=i,
                            xyz=f.xyz[i], velocity_mps=f.velocities[i], hits=1, age=1))
    return tracks


def tracked_sim_frame(tracker, f) -> tuple[list[Track], dict]:
    """Run a person tracker on one sim frame; returns its tracks and track id -> true person id
    (from the detection each track matched; coasting tracks and false detections get none)."""
    from edge_app.types import Detections
    det = Detections(f.boxes.astype(np.float32), np.ones(len(f.boxes), np.float32), None,
                     f.xyz.astype(np.float32), None, f.index)
    tracks = tracker.update(det)
    truth = {}
    for t in tracks:
        if t.det_index is not None and f.person_ids[t.det_index] >= 0:
            truth[int(t.id)] = int(f.person_ids[t.det_index])
    return tracks, truth


def world_scores(scene, settings, interval_s: float, max_frames: Optional[int] = None) -> dict:
    """Metric grouping of everyone from the top-down world positions (T-DANTE's setting)."""
    from edge_app.eval.sim import world_frames
    scores = GroupScores()
    for k, wf in enumerate(world_frames(scene, interval_s)):
        if max_frames is not None and k >= max_frames:
            break
        n = len(wf.ids)
        xyz = np.c_[wf.positions[:, 0], np.zeros(n), wf.positions[:, 1]]
        vel = np.c_[wf.velocities[:, 0], np.zeros(n), wf.velocities[:, 1]]
        adj, _ = metric_adjacency(xyz, vel, settings.metric)
        scores.add([[int(wf.ids[i]) for i in g] for g in components(adj)], [m for _, m in wf.true_groups])
    return scores.figures()


def camera_scores(frames, settings, sim, tracker=None, mot: bool = True, boxes: bool = True) -> dict:
    """Run the group pipeline over virtual-camera ``frames`` (SimFrame) and score it.

    Person tracks carry the true ids, or come from ``tracker`` (mapped to true ids through
    the detection each matched). ``mot`` / ``boxes``: also CLEAR MOT of the group tracks and
    group-box P/R per IoU. ``ms_per_frame``: mean cost of ``GroupPipeline.update``."""
    pipeline = GroupPipeline(settings)
    scores, tracks_mot = GroupScores(), (GroupMOT() if mot else None)
    crowded_frames, spent = 0, 0.0
    size = (sim.image_width, sim.image_height)
    for f in frames:
        tracks, true_id = (sim_frame_tracks(f), None) if tracker is None else tracked_sim_frame(tracker, f)
        t0 = time.perf_counter()
        groups, _, crowded = pipeline.update(tracks, size, f)
        spent += time.perf_counter() - t0
        crowded_frames += int(crowded)
        detected = pipeline.last_detected
        truth = [m for _, m in f.true_groups]
        det_boxes = true_boxes = None
        if boxes or mot:
            box_of = {t.id: t.box for t in tracks}
            vis_box = dict(zip(f.visible_ids.tolist(), f.visible_boxes))
            det_boxes = np.array([_union_box(np.array([box_of[m] for m in g])) for g in detected]).reshape(-1, 4)
            true_boxes = np.array([_union_box(np.array([vis_box[m] for m in g])) for g in truth]).reshape(-1, 4)
        if true_id is not None:  # score membership in true person ids; unmatched tracks get -id
            detected = [[true_id.get(m, -m) for m in g] for g in detected]
        scores.add(detected, truth, det_boxes if boxes else None, true_boxes if boxes else None)
        if tracks_mot is not None:
            tracks_mot.add([gi + 1 for gi, _ in f.true_groups], true_boxes,
                           [g.id for g in groups], np.array([g.box for g in groups]).reshape(-1, 4))
    out = scores.figures()
    out["crowded_share"] = crowded_frames / max(scores.frames, 1)
    out["ms_per_frame"] = 1e3 * spent / max(scores.frames, 1)
    if tracks_mot is not None:
        out["mot"] = tracks_mot.figures()
    return out


def eval_groups(scene_dir: str, method: str, camera: str, config: Config,
                max_frames: Optional[int] = None, person_tracker: Optional[str] = None) -> dict:
    """Score ``method`` on one ETH/UCY scene (``scene_dir`` holds obsmat.txt + groups.txt).

    ``camera``: ``still`` / ``moving`` run the virtual robot camera; person tracks carry
    the true ids, or come from ``edge_app.tracking.make_tracker`` when ``person_tracker``
    names one (``"sort"``, ...; its tracks are mapped to true ids through the detection
    each matched, for the F1 scores). ``world`` (regroup-metric only) groups
    everyone from the top-down world positions, as T-DANTE does.
    Returns ``f1_23, f1_1, precision_23, recall_23, precision_1, recall_1`` (fractions),
    ``box_pr`` per IoU threshold and ``mot`` (group tracks; virtual camera only).
    """
    from edge_app.eval.sim import load_scene
    if method not in METHODS:
        raise ValueError(f"method: {method!r} is not one of {list(METHODS)}")
    if camera not in CAMERAS:
        raise ValueError(f"camera: {camera!r} is not one of {list(CAMERAS)}")
    for name in ("obsmat.txt", "groups.txt"):
        if not os.path.exists(os.path.join(scene_dir, name)):
            raise FileNotFoundError(f"{scene_dir}: no {name} (a scene folder holds obsmat.txt and groups.txt)")
    scene = load_scene(scene_dir)
    settings = dataclasses.replace(config.groups, method=method)
    figures = {"scene": scene.name, "method": method, "camera": camera, "person_tracks": "true ids"}
    if camera == "world":
        if method != "regroup-metric":
            raise ValueError(f"camera world: only regroup-metric works without images, not {method!r}")
        figures.update(world_scores(scene, settings, config.eval.sim.annotation_interval_s, max_frames))
        figures["person_tracks"] = "world positions, everyone"
    else:
        from edge_app.eval.sim import VirtualCamera
        tracker = None
        if person_tracker:
            from edge_app.tracking import make_tracker
            tracker = make_tracker(dataclasses.replace(config.tracking, tracker=person_tracker))
            figures["person_tracks"] = person_tracker
        from edge_app.progress import progress

        frames = progress(VirtualCamera(scene, config.eval.sim, camera).frames(max_frames),
                          desc=f"eval groups {os.path.basename(os.path.normpath(scene_dir))}", unit="frame")
        figures.update(camera_scores(frames, settings, config.eval.sim, tracker))
    return figures


def format_groups_table(figures: dict) -> str:
    """Readable summary of ``eval_groups`` figures."""
    f = figures
    lines = [f"scene {f.get('scene')}  method {f.get('method')}  camera {f.get('camera')}  "
             f"frames {f.get('frames')}  groups true {f.get('true_groups')} / detected {f.get('detected_groups')}",
             f"{'criterion':<10} {'precision':>9} {'recall':>7} {'F1':>6}"]
    for k, label in (("23", "T = 2/3"), ("1", "T = 1")):
        lines.append(f"{label:<10} {f[f'precision_{k}']:>9.3f} {f[f'recall_{k}']:>7.3f} {f[f'f1_{k}']:>6.3f}")
    if "box_pr" in f:
        lines.append("group boxes  IoU " + " ".join(f"{t:>5}" for t in f["box_pr"]))
        lines.append("  precision      " + " ".join(f"{v['precision']:>5.2f}" for v in f["box_pr"].values()))
        lines.append("  recall         " + " ".join(f"{v['recall']:>5.2f}" for v in f["box_pr"].values()))
    if "mot" in f:
        m = f["mot"]
        fmt = lambda v: "-" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))  # noqa: E731
        lines.append("group tracks  " + "  ".join(f"{k} {fmt(m[k])}" for k in
                                                  ("MOTA", "MOTP_IoU_pct", "IDF1", "IDs", "FP", "FN", "MT", "ML", "GT")))
    return "\n".join(lines)
