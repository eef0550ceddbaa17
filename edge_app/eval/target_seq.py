"""Per-identity target protocol on a MOT-layout sequence: schedule, ground truth, scoring.

For each gt identity with enough visible frames the pipeline is run with that person
selected at its first sighting (:func:`selection_track`); this module holds the pure
parts: which video frames a 5 Hz loop takes, the visible gt rows, the selection, and the
figures of one run (see :func:`score_identity`).

Clock: video frame k (0-based) is gt frame k + 1 and is shown at t = k / frameRate
(``seqinfo.ini``). The live loop takes the newest frame every 1 / rate_hz s
(``runtime.realtime``); on a 7 fps sequence at 5 Hz it takes frames 0, 1, 2, 4, 5, 7, ...
(5 of every 7), on a 25 fps one every 5th. Only the frames the loop takes are scored:
the others have no output. "Visible" = a gt row that counts (MOT15: column 7 != 0).
"""
from __future__ import annotations

import configparser
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
from scipy.optimize import linear_sum_assignment

from edge_app.tracking.assignment import iou_matrix
from edge_app.tracking.mot_io import read_gt

MATCH_IOU = 0.5


@dataclass
class SequenceInfo:
    name: str
    fps: float
    length: int
    width: int
    height: int


def read_seqinfo(seq_dir: str | Path) -> SequenceInfo:
    """``seqinfo.ini`` of a MOT sequence; a missing file or field is named."""
    path = Path(seq_dir) / "seqinfo.ini"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no seqinfo.ini (frameRate, seqLength, imWidth, imHeight)")
    cp = configparser.ConfigParser()
    cp.read(path)
    try:
        sec = cp["Sequence"]
        info = SequenceInfo(sec.get("name", Path(seq_dir).name), float(sec["frameRate"]), int(sec["seqLength"]),
                            int(sec["imWidth"]), int(sec["imHeight"]))
    except (KeyError, ValueError) as e:
        raise ValueError(f"{path}: [Sequence] field {e} missing or not a number") from None
    if info.fps <= 0 or info.length <= 0:
        raise ValueError(f"{path}: frameRate {info.fps} and seqLength {info.length} must be positive")
    return info


def read_visible_gt(seq_dir: str | Path) -> dict:
    """``{gt frame (1-based): {person id: box x1 y1 x2 y2}}`` of the rows that count
    (``mot_io.read_gt``: MOT15 rows flagged 0 are dropped, as the devkit and TrackEval do)."""
    path = Path(seq_dir) / "gt" / "gt.txt"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no ground truth")
    table = read_gt(str(path))
    out: dict = {}
    for f, pid, (x, y, w, h) in zip(table.frames, table.ids, table.tlwh):
        out.setdefault(int(f), {})[int(pid)] = np.array([x, y, x + w, y + h], np.float64)
    return out


def loop_frames(n_frames: int, fps: float, rate_hz: float) -> list:
    """0-based video frames a loop at ``rate_hz`` takes (newest frame at each tick)."""
    out, j = [], 0
    while True:
        k = int(np.floor(j * fps / rate_hz + 1e-9))
        if k >= n_frames:
            return out
        if not out or k != out[-1]:
            out.append(k)
        j += 1


def identities(gt: dict, frames: list, min_frames: int) -> list:
    """gt ids with at least ``min_frames`` visible frames in the sequence, by id."""
    counts: dict = {}
    for f in gt.values():
        for pid in f:
            counts[pid] = counts.get(pid, 0) + 1
    return sorted(p for p, n in counts.items() if n >= min_frames)


def match_boxes(boxes_a: dict, boxes_b: dict) -> dict:
    """Hungarian on IoU >= 0.5 between two ``{id: box}`` sets: ``{a id: b id}``."""
    if not boxes_a or not boxes_b:
        return {}
    ka, kb = list(boxes_a), list(boxes_b)
    iou = iou_matrix(np.stack([boxes_a[k] for k in ka]), np.stack([boxes_b[k] for k in kb]))
    rows, cols = linear_sum_assignment(-iou)
    return {ka[r]: kb[c] for r, c in zip(rows, cols) if iou[r, c] >= MATCH_IOU}


def selection_track(gt_frame: dict, pid: int, tracks, owners: dict) -> Optional[int]:
    """The track to select person ``pid`` on in this frame, or None: the track that the
    one-to-one match (Hungarian, IoU >= 0.5) of the frame's reported tracks to *all* its gt
    people gives the person, and that was no one else's before. ``owners``: track id -> the
    gt person it was first matched to (this frame included). Two people walking together:
    a track that is someone else's can cover the person when it steps out in front; selected
    on it, the run would follow the other person and exclude the person's own track."""
    if pid not in gt_frame:
        return None
    seen = {t.id: np.asarray(t.box, np.float64) for t in tracks if t.det_index is not None}
    tid = match_boxes(gt_frame, seen).get(pid)
    return tid if tid is not None and owners.get(tid, pid) == pid else None


@dataclass
class FrameOutcome:
    """What one loop frame of one identity's run reported (the replay's record)."""

    frame: int                      # 0-based video frame
    t: float
    state: str
    target_id: Optional[int]        # reported target id (None while lost / none)
    score: Optional[float]
    tracks: dict                    # reported track id -> box
    detections: list                # this frame's detection boxes
    reidentified: bool = False      # a re-identification happened in this frame
    measured: bool = False
    excluded: frozenset = frozenset()   # track ids on the exclusion list after this frame


def _centre(b):
    return np.array([(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0])


LOSS_CAUSES = ("wrong_track", "coasting", "no_track", "excluded", "lost")


def loss_cause(o: FrameOutcome, pid: int, g: dict) -> str:
    """Why a frame where person ``pid`` was detected is a miss: ``no_track`` (no reported
    track on the person: the tracker has not confirmed it), ``excluded`` (the person's track
    is on the exclusion list), ``lost`` (its track is there, not excluded, and the target
    is lost: not re-identified yet), ``coasting`` (the target's own track missed this frame
    and the state waits, ``lost_after_s``), ``wrong_track`` (a target is reported on someone
    else's or nobody's box), checked in this order."""
    on_person = [tid for tid, gid in match_boxes(o.tracks, g).items() if gid == pid]
    if o.target_id is not None and o.target_id in o.tracks:
        return "wrong_track"
    if o.target_id is not None:
        return "coasting"
    if not on_person:
        return "no_track"
    return "excluded" if on_person[0] in o.excluded else "lost"


def _note_return(returns: list, t: float, gt_frame: int, t_last_seen, hit: bool, absence_s: float) -> None:
    """A frame where the person is visible: open a return after an absence of ``absence_s``
    and close every open one at the first success."""
    if t_last_seen is not None and t - t_last_seen >= absence_s:
        returns.append({"t": round(t, 3), "frame": gt_frame, "absent_s": round(t - t_last_seen, 3),
                        "reacquired_s": None})
    for r in returns:
        if hit and r["reacquired_s"] is None:
            r["reacquired_s"] = round(t - r["t"], 3)


def _note_reid(reids: list, o, who, pid: int) -> None:
    """Record a re-identification of this frame, or judge the last one that matched nobody."""
    if o.reidentified:
        reids.append({"frame": o.frame + 1, "t": round(o.t, 3), "picked": who, "target_id": o.target_id,
                      "score": None if o.score is None else round(o.score, 4), "correct": who == pid})
    elif reids and reids[-1]["picked"] == 0 and o.target_id == reids[-1]["target_id"] and who:
        # a box on a partly hidden person can miss IoU 0.5 at the switch: the person picked is the
        # first one the new target's track matches while it is the target
        reids[-1].update(picked=who, correct=who == pid, judged_frame=o.frame + 1)


def lost_spells(outcomes: list, flicker_s: float = 1.0) -> tuple:
    """``(spells, flickers)``: spells of state ``lost`` that follow a frame with a target
    (tracking / reidentified), and of them those that end with a target again within
    ``flicker_s`` of their start (the state flickering while the target's track coasts)."""
    spells = flickers = 0
    start, prev = None, None
    for o in outcomes:
        if o.state == "lost" and prev in ("tracking", "reidentified"):
            spells, start = spells + 1, o.t
        elif o.state in ("tracking", "reidentified") and prev == "lost" and start is not None:
            flickers += o.t - start <= flicker_s + 1e-9
            start = None
        prev = o.state
    return spells, flickers


def score_identity(pid: int, outcomes: list, gt: dict, success_px: float = 50.0,
                   absence_s: float = 1.0, start_frame: int = 1) -> dict:
    """Figures of one identity's run from its selection (gt frame ``start_frame``) on.

    Per loop frame, reported track boxes and gt boxes are matched (Hungarian, IoU >= 0.5).
    success: the reported target's centre within ``success_px`` of the person's gt centre,
    over the visible frames; reid_success: the same over the visible frames where some
    detection matches the person (what the re-ID can be blamed for). A re-identification
    is correct when the new target's box matches this person; when it matches nobody at
    the switch, the first person its track matches while it stays the target is the one
    picked (``judged_frame``), and nobody if it never does. False-target frames: a
    target box is reported while the person is not visible. A return: the person visible
    again after at least ``absence_s`` unseen; re-acquired at the first success after it.
    ``losses``: why each detected-but-missed frame was missed (:func:`loss_cause`);
    ``lost_spells`` / ``flickers``: :func:`lost_spells` (the flicker: back within ``absence_s``)."""
    visible = detected = hits = hits_detected = false_frames = 0
    losses = dict.fromkeys(LOSS_CAUSES, 0)
    reids, timeline = [], []
    absent_since, returns, t_last_seen = None, [], None
    for o in outcomes:
        if o.frame + 1 < start_frame:
            continue
        g = gt.get(o.frame + 1, {})
        truth = g.get(pid)
        tbox = o.tracks.get(o.target_id) if o.target_id is not None else None
        who = None
        if tbox is not None:
            m = match_boxes({0: tbox}, g)
            who = m.get(0, 0)          # 0: the reported target is nobody in the gt
        det_seen = truth is not None and bool(match_boxes({0: truth}, dict(enumerate(o.detections))))
        hit = (truth is not None and tbox is not None
               and np.hypot(*(_centre(tbox) - _centre(truth))) <= success_px)
        if truth is not None:
            visible += 1
            detected += det_seen
            hits += hit
            hits_detected += hit and det_seen
            if det_seen and not hit:
                losses[loss_cause(o, pid, g)] += 1
            _note_return(returns, o.t, o.frame + 1, t_last_seen, hit, absence_s)
            t_last_seen = o.t
        elif tbox is not None:
            false_frames += 1
        _note_reid(reids, o, who, pid)
        timeline.append([o.frame + 1, int(truth is not None), int(det_seen), o.state,
                         None if o.score is None else round(o.score, 4), who, int(bool(hit))])
    correct = sum(r["correct"] for r in reids)
    spells, flickers = lost_spells([o for o in outcomes if o.frame + 1 >= start_frame], absence_s)
    return {
        "id": pid, "visible_frames": visible, "detected_frames": detected,
        "success_rate": hits / visible if visible else None,
        "reid_success_rate": hits_detected / detected if detected else None,
        "reidentifications": reids, "correct_reidentifications": correct,
        "wrong_reidentifications": len(reids) - correct, "false_target_frames": false_frames,
        "losses": losses, "lost_spells": spells, "flickers": flickers,
        "returns": returns, "timeline_columns": ["gt_frame", "visible", "detected", "state", "score",
                                                 "reported_gt_id", "hit"],
        "timeline": timeline,
    }


def summarise(per_id: list) -> dict:
    """The over-all figures of a list of :func:`score_identity` results."""
    def mean(key):
        v = [p[key] for p in per_id if p.get(key) is not None]
        return float(np.mean(v)) if v else None

    reacq = [r["reacquired_s"] for p in per_id for r in p["returns"] if r["reacquired_s"] is not None]
    never = sum(1 for p in per_id for r in p["returns"] if r["reacquired_s"] is None)
    return {
        "identities": len(per_id),
        "mean_success_rate": mean("success_rate"), "mean_reid_success_rate": mean("reid_success_rate"),
        "wrong_reidentifications": sum(p["wrong_reidentifications"] for p in per_id),
        "correct_reidentifications": sum(p["correct_reidentifications"] for p in per_id),
        "false_target_frames": sum(p["false_target_frames"] for p in per_id),
        "losses": {k: sum(p.get("losses", {}).get(k, 0) for p in per_id) for k in LOSS_CAUSES},
        "lost_spells": sum(p.get("lost_spells", 0) for p in per_id),
        "flickers": sum(p.get("flickers", 0) for p in per_id),
        "returns": sum(len(p["returns"]) for p in per_id), "returns_never_reacquired": never,
        "median_reacquire_s": float(np.median(reacq)) if reacq else None,
        "min_reid_success_rate_100": min((p["reid_success_rate"] for p in per_id
                                          if p["visible_frames"] >= 100 and p["reid_success_rate"] is not None),
                                         default=None),
    }


def format_target_seq_table(fig: dict) -> str:
    """One line per identity and the over-all line."""
    lines = [f"{fig.get('sequence', '')}: {fig['identities']} identities with >= {fig.get('min_frames')} visible "
             f"frames, loop {fig.get('rate_hz')} Hz on a {fig.get('fps')} fps sequence",
             f"{'id':>4}{'visible':>9}{'detected':>10}{'success':>9}{'reid_succ':>10}{'reID ok':>8}"
             f"{'wrong':>7}{'false':>7}{'returns':>8}"]
    for p in fig["per_identity"]:
        sr = "-" if p["success_rate"] is None else f"{p['success_rate']:.3f}"
        rr = "-" if p["reid_success_rate"] is None else f"{p['reid_success_rate']:.3f}"
        lines.append(f"{p['id']:>4}{p['visible_frames']:>9}{p['detected_frames']:>10}{sr:>9}{rr:>10}"
                     f"{p['correct_reidentifications']:>8}{p['wrong_reidentifications']:>7}"
                     f"{p['false_target_frames']:>7}{len(p['returns']):>8}")
    f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
    lines.append(f"mean success {f(fig['mean_success_rate'])}, mean reid_success {f(fig['mean_reid_success_rate'])}, "
                 f"re-identifications {fig['correct_reidentifications']} correct / "
                 f"{fig['wrong_reidentifications']} wrong, false-target frames {fig['false_target_frames']}, "
                 f"median re-acquisition {f(fig['median_reacquire_s'])} s over {fig['returns']} returns "
                 f"({fig['returns_never_reacquired']} never)")
    return "\n".join(lines)
