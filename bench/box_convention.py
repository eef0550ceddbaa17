"""The box convention (``tracking.box_*``) on real video: how YOLO11n-pose's person boxes sit
against MOT15's gt boxes, the width correction fitted on each sequence, and the demo profile's
appearance tracker replayed on ``bench/realvideo.py``'s cached demo detections with each
convention, leave-one-sequence-out (the width fitted on TUD-Campus is held out for PETS09-S2L1
and the other way round).

    python bench/realvideo.py detect --only demo      # the cached detections (once)
    python bench/box_convention.py                    # -> bench/results/box_convention.{md,json}

The fit: detections matched one-to-one to gt at IoU >= 0.5 (Hungarian on IoU, per frame); the
width scale is 1 / the median of detected width / gt width. Replays feed the cached detections,
descriptors and the video's frames (the colour part reads them) to the appearance tracker with
the demo profile's tracking section, each row's ``tracking.box_*`` on top, and score as
``realvideo.py track`` does.
"""
from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import realvideo as rv          # noqa: E402
import tracking as tb           # noqa: E402
from edge_app.eval.mot import score_sequences, scored_sequence          # noqa: E402
from edge_app.tracking.assignment import iou_matrix                     # noqa: E402
from edge_app.tracking.mot_io import read_gt                            # noqa: E402

PROFILE = "config/profiles/vtest-demo.yaml"
KEYS = ["HOTA", "DetA", "AssA", "LocA", "IDF1", "MOTA", "IDs"]


def gt_of(seq: str, last: int):
    return tb.keep_frames(read_gt(str(rv.DATA / seq / "gt" / "gt.txt")), last)


def box_fit(seq: str) -> dict:
    """Median ratios of matched detected to gt boxes (width, height) and centre offsets."""
    frames, z = rv.load_cached("demo", seq)
    gt = gt_of(seq, int(z["frames"].max()))
    d_all, g_all = [], []
    for d in frames:
        g = gt.tlwh[gt.frames == d.frame_index]
        if not len(g) or not len(d.boxes):
            continue
        g = np.c_[g[:, :2], g[:, :2] + g[:, 2:]]
        iou = iou_matrix(d.boxes, g)
        r, c = linear_sum_assignment(-iou)
        ok = iou[r, c] >= 0.5
        d_all.append(d.boxes[r[ok]])
        g_all.append(g[c[ok]])
    D, G = np.concatenate(d_all).astype(float), np.concatenate(g_all)
    gw, dw = G[:, 2] - G[:, 0], D[:, 2] - D[:, 0]
    ratio = dw / gw
    return {"pairs": int(len(D)), "width_ratio_median": float(np.median(ratio)),
            "width_ratio_p10_p90": [float(np.percentile(ratio, 10)), float(np.percentile(ratio, 90))],
            "height_ratio_median": float(np.median((D[:, 3] - D[:, 1]) / (G[:, 3] - G[:, 1]))),
            "centre_offset_median_abs": float(np.median(np.abs((D[:, 0] + D[:, 2] - G[:, 0] - G[:, 2]) / 2 / gw))),
            "width_scale": float(1.0 / np.median(ratio))}


def replay(seq: str, centre: str, width_scale: float, video_frames: list) -> dict:
    frames, z = rv.load_cached("demo", seq)
    rate, _ = tb.seq_info(seq)
    base = rv.load_cfg(PROFILE).tracking
    t = tb.OurTracker("appearance", rate, dataclasses.replace(base, box_centre=centre, box_width_scale=width_scale))
    rows = []
    for det in frames:
        rows += [(det.frame_index, i, b, s) for i, b, s in rv.our_step(t, det, video_frames[det.frame_index - 1])]
    fig = score_sequences([scored_sequence(seq, gt_of(seq, int(z["frames"].max())), tb._table(rows))])["OVERALL"]
    return {k: fig[k] for k in KEYS}


def video(seq: str) -> list:
    v = rv.VideoFrames(rv.video_of(seq, "~/.cache/edge_app"))
    out = []
    while True:
        ok, bgr = v.cap.read()
        if not ok:
            break
        out.append(bgr)
    v.close()
    return out


def main() -> None:
    seqs = ["PETS09-S2L1", "TUD-Campus"]
    fits = {s: box_fit(s) for s in seqs}
    w = {s: round(fits[s]["width_scale"], 3) for s in seqs}
    rows = [("detector's boxes", "box", 1.0), ("keypoint centre", "keypoints", 1.0),
            (f"width {w['TUD-Campus']} (TUD-Campus fit)", "box", w["TUD-Campus"]),
            (f"width {w['PETS09-S2L1']} (PETS09-S2L1 fit)", "box", w["PETS09-S2L1"]),
            (f"keypoint centre + width {w['TUD-Campus']} (TUD-Campus fit; the demo profile)", "keypoints",
             w["TUD-Campus"]),
            (f"keypoint centre + width {w['PETS09-S2L1']} (PETS09-S2L1 fit)", "keypoints", w["PETS09-S2L1"])]
    figures = {}
    for seq in seqs:
        frames = video(seq)
        for label, centre, scale in rows:
            figures.setdefault(label, {})[seq] = replay(seq, centre, scale, frames)
            print(seq, label, {k: round(v, 4) for k, v in figures[label][seq].items()}, flush=True)
    lines = ["# Box convention (`tracking.box_*`) on the demo detections", "",
             f"{time.strftime('%Y-%m-%d %H:%M')} · load {os.getloadavg()[0]:.1f} · `python bench/box_convention.py` "
             "on `bench/realvideo.py`'s cached demo detections (640 + auto band, INT8); the demo profile's "
             "appearance tracker, each row's `tracking.box_*` on top.", "",
             "Detected vs gt boxes (matched at IoU >= 0.5):", "",
             "| sequence | pairs | width ratio median (p10-p90) | height ratio median | centre offset median (of gt width) | width scale 1 / median |",
             "|---|---|---|---|---|---|"]
    for s in seqs:
        f = fits[s]
        lines.append(f"| {s} | {f['pairs']} | {f['width_ratio_median']:.3f} ({f['width_ratio_p10_p90'][0]:.2f}-"
                     f"{f['width_ratio_p10_p90'][1]:.2f}) | {f['height_ratio_median']:.3f} | "
                     f"{f['centre_offset_median_abs']:.3f} | {f['width_scale']:.3f} |")
    lines += ["", "A width fitted on one sequence is held out for the other (in-sample on its own).", "",
              "| convention | " + " | ".join(f"{s} {k}" for s in seqs for k in ("HOTA", "DetA", "AssA", "LocA", "IDF1"))
              + " |", "|---|" + "---|" * 10]
    for label, _, _ in rows:
        cells = [f"{figures[label][s][k]:.3f}" for s in seqs for k in ("HOTA", "DetA", "AssA", "LocA", "IDF1")]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    (rv.RESULTS / "box_convention.md").write_text("\n".join(lines) + "\n")
    (rv.RESULTS / "box_convention.json").write_text(json.dumps({"fits": fits, "figures": figures}, indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
