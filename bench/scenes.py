"""Benchmark scenes (not a test): the whole pipeline on composited ETH/UCY scenes, per tracker.

    .venv/bin/python bench/scenes.py [--config YAML] [--scenes eth hotel zara01]
        [--cameras still following] [--trackers sort bytetrack depth_sort appearance]
        [--seed 0] [--work DIR] [--results DIR]

The table in bench/results/scenes.md runs the detector at 960 (``--config
config/profiles/detector-960.yaml``, models exported with the same ``--config``); the one in
bench/results/scenes-640/ at the default 640.

For each scene x camera, ``make_scene_files`` renders the scene (sprite bank built on first use,
cached under export.cache_dir), then ``eval_scene`` runs the real pipeline (detector,
tracker, groups, OCBP target re-ID, at the 5 Hz main-loop rate) once per tracker and scores
it. Writes bench/results/scenes.{json,md} and one annotated frame per scene in
bench/results/scenes/ (ground truth green, the depth_sort run's tracks blue, its target red,
the true target yellow, groups orange).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from edge_app.config import load_config  # noqa: E402
from edge_app.eval import scenes as sc  # noqa: E402
from edge_app.runtime.entry import run_pipeline  # noqa: E402
from edge_app.cli_scenes import load_or_build_bank, make_scene_files  # noqa: E402
from export.scene_assets import bank_assets, vtest_video  # noqa: E402
from edge_app.inference.pose import PoseDetector  # noqa: E402
from edge_app.tracking.mot_io import read_mot  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
RESULTS = ROOT / "bench" / "results"
TARGET_GOAL = 0.97        # issue 7: target success rate with depth_sort + OCBP
GROUP_GAP_GOAL = 0.10     # issue 7: group F1 within 10 points of the exact-box score
FRAME_SCALE = 0.5         # annotated frames are stored at half size
FINDINGS = """
## Findings and changes (issue 7 follow-up)

Before (same bench, previous defaults), depth_sort target success: eth still 0.805, eth following
0.689, hotel still 0.922, hotel following 0.720, zara01 still 0.603, zara01 following 0.720.
Per-frame diagnosis of those runs (`diagnose_target`): every scene lost its first 3 frames (no
target: SORT reports every track in its first `min_hits` frames, but the state machine took only
confirmed ones); each reappearance after an occlusion cost 4-7 frames (the track was dropped after
`max_age` = 1 frame = 0.2 s, the new one hidden for `min_hits`, then re-ID asked for 2 confirming
frames plus one frame of worker latency); the following camera (f = 460 px, level, 1.2 m) cut the
target's legs off at 1.4 m (60.3 deg of person in a 55 deg vertical FOV: no pitch can fit it);
6 frames per following scene were detector misses on one target crop; zara01 still lost its last
15 frames to detector misses with the target walking away to 13 m (<= 80 px: the detector finds
16 % of the 60-80 px people and none of 40-60 px in these composites).

Changes, each from the method, the paper, units or a defect (no search on these scenes):
- reid.target: every reported track counts as visible (SORT's start-of-run rule now selects the
  target at frame 1); `confirm_frames` 1 (OCBP: one score above delta_ReID = 0.8).
- tracking.depth_sort: `max_age_s` = 1 s (DeepSORT A_max / ByteTrack track_buffer, 30 frames at
  30 fps; the (x, z) gate keeps a coasting track off a person at another depth), and
  `keep_confirmed` (DeepSORT's track states: a confirmed track re-found after a coast is
  reported at once instead of hiding `min_hits` frames again).
- eval.scenes camera: RealSense D455 colour (90 x 65 deg; f = 376.7 px at 640x480) pitched down
  10.47 deg, the pitch that centres a 1.7 m person 1.4 m ahead: the followed target is whole.
  The window also ends when the target walks beyond the depth range (`max_depth_m` 10 m): OCBP has
  no 3-D position for it there.
- Group F1 with no true group in the window is undefined (`-`), not 0. hotel: the hotel-following
  window holds no group at all (its 0.000 "exact" F1 was 0/0); hotel still had 7 true group-frames,
  and 24 of REGROUP's 27 groups on exact boxes paired the standing target with a walker passing
  near the camera whose box is clipped by the image bottom (the clipped bottom is not the foot
  point, so D_gp and D_h see two people side by side): a window and image-space-grouping limit, not
  a code bug.
- After (the table of that run; follow-up 2 below changed the scenes): depth_sort target
  success eth still 0.947, eth following 0.932, hotel still 0.947, hotel following 1.000,
  zara01 still 0.638, zara01 following 1.000; two of six scenes met 0.97. What was left: eth/hotel still lose 4 frames each at the second crossing, a
  new track (3 frames unreported + 1 frame of re-ID latency). In eth still the crosser's body cuts
  the target's detection at frame 58 (IoU 0.56 with the truth), the track is updated with that
  box and depth and misses the full detection at 59 (hotel still: same frames, not traced). eth following: 5 detector misses (frames 70-74) on the ccf
  crop p13, whose GrabCut mask lost the lower legs (96 of 128 rows kept); the sprite is then
  stretched to 1.7 m (eval.sprites: ccf crops are whole-person boxes and should keep their full
  height). zara01 still: the target walks away from the still camera to 10 m (64 px); 12 frames
  are detector misses below ~80 px and re-ID on the small, far crops is late (9 frames).
- The camera change gave new windows: eth still now follows a standing target (id 52) with 2 true
  group-frames in view (group F1 0 on exact boxes too), hotel still 9; their group F1 says little.
- hotel following and zara01 following had identical target rows: the following camera keeps the
  target at the same image place at the same size and it wears the same 14 crops in order, on the
  same floor; only the other people differ.

## Follow-up 2: whole-person sprites and occlusion-aware depth (this table)

- eval.sprites (defect): GrabCut dropped the lower legs of nearly every ccf crop (95-119 of 128
  rows kept, not only p13: dark trousers on a dark street), and the sprite, cut to the mask, was
  stretched to 1.7 m. A ccf crop is a whole-person box: it is now seeded with a sure-foreground
  column over its full height and keeps all 128 rows (width still cut to the mask); the bank is
  version 2 and a version-1 cache is rebuilt. This changes every scene (target, look-alikes and
  crossers are ccf sprites): narrower, unstretched people, so occlusions, hidden frames and
  windows differ from the previous table; before/after are not the same frames.
- tracking.positions (defect): a person's depth is measured without the pixels of the boxes in
  front of it (who is nearer: each person's depth on the pixels no other box covers), and the
  deprojected point is the mean of all confident torso keypoints (not only those with a reading).
- depth_sort + OCBP target success, before -> after: eth still 0.947 -> 1.000, eth following
  0.932 -> 0.895, hotel still 0.947 -> 1.000, hotel following 1.000 -> 1.000, zara01 still
  0.638 -> 0.607, zara01 following 1.000 -> 1.000 (four of six meet 0.97). Group F1 vs exact-box
  F1, before -> after: eth still 0.000/0.000 -> 0.000/0.000, eth following 0.500/0.889 ->
  0.600/0.842, hotel still 0.000/0.250 -> 0.316/0.235, hotel following undefined, zara01 still
  0.533/0.900 -> 0.697/0.885, zara01 following 0.820/0.772 -> 0.689/0.776.
- Which change did what (depth_sort rerun on these scenes with the previous positions.py, one
  run each): eth still 0.949 (frames 46-49 lost at the first crossing; the target's track read
  1.97 m, between its 2.52 m and the crosser's 1.42 m, at frame 56) vs 1.000 with the fix; hotel
  still 1.000 and eth following 0.895 either way (their changes come from the new scenes).
- eth following now: no detector miss on the target (frames 70-74 before); 8 frames lost at the
  two crossings (45-48, 59-62), each a new track (3 frames unreported + 1 of re-ID). At 43 the
  target's coasting track took a low-score (0.26) partial detection while the target was hidden
  and drifted off it; at 58 its track took the crosser's own detection (0.79 m vs 1.44 m, inside
  the gate after a coast). zara01 still: 20 detector misses on the far, small target (frames 40, 45,
  47-64).

## Follow-up 3: the tracker as specified, a physical motion model, and the detector at 960

Diagnosed on cached detections of these scenes (frame by frame), each change from the
method, units or a reference implementation; no value was searched:
- tracking.depth_sort: where a detection and a track both have a position, the chi-square
  gate on (x, z) decides the pair, IoU is only part of the cost (issue 3: "cost -IoU + d^2,
  gated at chi2(2 dof, 0.95); without depth plain IoU SORT"). Before, IoU >= 0.3 was also
  required: eth following lost the target at its first crossing because the crosser cut the
  target's box (IoU 0.29-0.31 between two cut boxes of the same person at the same 1.44 m).
- tracking.depth_sort: (x, z) noise in physical units, white acceleration 1 m/s^2 (as the
  target filter) and 1.4 m/s initial velocity spread, scaled by the frame period. Before:
  0.1 m/frame per frame (2.5 m/s^2 at 5 Hz) and 1 m/frame (5 m/s): a track coasting two
  frames accepted a crosser 0.65 m nearer (eth following, frame 58) and young tracks, with
  metres of spread, took detections from older ones.
- tracking.assignment: SORT's rule (least total cost over all pairs, then pairs failing the
  gate dropped) for sort and depth_sort; cost-limited matching (lapjv cost_limit / DeepSORT)
  for bytetrack and appearance. Before: the most feasible pairs first, which traded one good
  match for two poor ones (eth following at 960, frame 45: the target's track took the
  crosser so that a young track could take the target).
- Detector at 960 (config/profiles/detector-960.yaml) for this table: at 640 YOLO11n-pose
  misses the zara01-still target once it is below about 80 px (20 frames); at 960 it is
  found to the end of the window. The run at 640 is in bench/results/scenes-640/.
- depth_sort + OCBP target success, before (640, follow-up 2) -> now at 640 -> now at 960:
  eth still 1.000 -> 1.000 -> 1.000; eth following 0.895 -> 0.974 -> 1.000; hotel still
  1.000 -> 1.000 -> 1.000; hotel following 1.000 -> 0.961 -> 1.000; zara01 still 0.607 ->
  0.672 -> 1.000; zara01 following 1.000 -> 1.000 -> 1.000.
- Group F1 on eth following stays far from the exact-box score (0.429 vs 0.842 at 960 with
  depth_sort, 0.765 with bytetrack): the following camera turns, people move 150-170 px a
  frame across the image while their detections are good (IoU 0.8-0.99 with the truth), so
  their tracks restart and stay hidden for min_hits frames in the few frames a group is in
  view (20 group-frames in the window). The scenes now record the robot pose with each
  frame; compensating depth_sort's tracks with it was tried and not kept: the followed target
  moves with the robot, and the real ETH annotations stand still and then step 0.6 m in
  0.2 s, so a world-frame track of the target was gated off it (target success 0.83-0.88).

## Follow-up 4: a following camera that moves like a robot

- eval.scenes (defect): the following camera was put 1.4 m behind the target's walking
  direction every frame. The eth target (id 51) stands for 10 s and then shuffles 0.2-0.4 m
  this way and that, as ETH's annotations do; each shuffle flipped its "walking direction"
  and swung the camera round it: 3.0 m/s, 15 m/s^2 and 25 deg a frame (125 deg/s; hotel 10,
  zara01 6 deg a frame). No robot moves so, and it is what cut the eth-following tracks
  (people crossing the image at 150-170 px a frame). The camera is now a differential-drive
  robot that pursues the target: it turns to face it and drives to keep 1.4 m (forward while
  the target is farther or walks away, backward while it is nearer), within a mobile base's
  limits (ROS base_local_planner defaults: 1.0 rad/s turn, 3.2 rad/s^2, 2.5 m/s^2; top speed
  1.5 m/s, above walking speed). Measured on the recorded poses: eth following now turns at
  most 2.1 deg a frame (0.8 m/s at most), hotel 2.3 (0.8 m/s), zara01 2.9 (1.3 m/s). Same
  targets and windows; the frames differ.
  A first version that never backed off lost the eth and hotel targets when they stepped
  back to 0.97 / 1.18 m (head out of the image, not detected; eth target 0.855).
- tracking.depth_sort (defects, each traced frame by frame on these scenes): d^2 now enters
  the cost capped at the gate, and a pair without a comparable position (either side has no
  depth) is charged the gate. Uncapped (hotel following, frame 41), a newcomer 0.8 m away
  (d^2 15 with the target's track) and a walker's track 4 m away (d^2 86 with the target's
  detection) made "target track + newcomer, walker track + target" the cheapest full
  assignment; both pairs were then dropped and the target lost its track. Charged nothing
  (eth following, frame 18), a depth-less fragment (IoU 0.31) outbid a walker's own detection
  (IoU 0.50, d^2 0.3), which started a new, hidden track. With no depth at all every pair
  costs gate - IoU: SORT's matching exactly (TUD figures unchanged). Also: per-frame
  velocities are rescaled when the frame period changes (a dropped frame in live mode), and
  bytetrack's lost-track buffer is seconds of the frame clock (`max_lost_s` 1.0: ByteTrack's
  30 frames at 30 fps; it was 30 frames = 6 s at 5 Hz).
- depth_sort + OCBP target success (960): 1.000 on all six scenes, as before; with the
  robot camera and before the depth_sort fixes: eth following 0.961, hotel following 0.921.
- tracking.positions (defect): at 960 YOLO gives duplicate detections of one person (eth
  following, frame 18: scores 0.77 / 0.40 / 0.27, IoU 0.44-0.64 with each other). At one
  depth each was taken as the others' occluder ("a tie hides the overlap from both") and none
  kept a depth pixel, so the person's track took a depth-less fragment. A tie now goes to the
  box measured on its own pixels, then to the more confident detection (real depth noise
  breaks such ties at random; the rendered, flat-per-person depth makes them exact).
- Group F1 on eth following (960): 0.526 before the positions fix, 0.632 after, vs 0.783 on
  exact boxes: gap 0.151, still beyond 0.10 (bytetrack 0.909, appearance 0.778). The window
  holds one true group (53 + 54, walking away at 1.8 m/s) for 11 frames, so each frame moves
  the F1 by 0.05-0.09. depth_sort reports the pair from frame 15, two frames after the exact
  boxes (13): each new track is hidden for min_hits = 3 detections. At frame 21 53's
  detection is half as wide as before (27 px) and REGROUP pairs 56 + 58 instead.
- At the default 640 (bench/results/scenes-640/, same code): target success 1.000 on five
  scenes, zara01 still 0.672 (20 detector misses of the far target below about 80 px, as
  before); group F1 eth following 0.800 vs 0.783 exact, zara01 still 0.711 vs 0.885 (the
  far people are missed), the others within 0.10.

## Follow-up 5: depth_sort confirms new tracks in seconds

- tracking.depth_sort: SORT's `min_hits` = 3 frames becomes `min_hits_s` = 0.12 s (SORT's 3
  frames at TUD's 25 fps), counted in the fewest whole frames of the current period that
  last that long: 3 at 25 fps, 1 at 5 Hz, so a new person is reported from its second
  detection instead of its fourth (0.6 s later at 5 Hz). Chosen on TUD, not on these
  scenes: bench/tracking.py now also runs TUD taken at 5 Hz (every 5th frame, all 5 phases),
  where depth_sort scores HOTA 0.521 / IDF1 0.740 / MOTA 0.632 with 1 frame against 0.497 /
  0.722 / 0.583 with 3 (FP 54 vs 35, FN 431 vs 566); at 25 fps the rule gives 3 frames and
  the TUD table is unchanged. (Both values were also run on these scenes first, min_hits 1
  and 2; the table here is the rerun with the committed rule.)
- depth_sort before -> after, 960: MOTA, IDF1 and HOTA rise on all six scenes (eth still
  IDF1 0.926 -> 0.945, eth following 0.838 -> 0.866, hotel still 0.657 -> 0.737, hotel
  following 0.799 -> 0.836, zara01 still 0.897 -> 0.915, zara01 following 0.922 -> 0.930);
  at 640 too (IDF1 +0.03 to +0.09). Target success unchanged (960: 1.000 on all six; 640:
  zara01 still 0.672, the others 1.000). The other trackers' rows are identical to the
  previous run.
- Group F1 (960): eth following 0.632 -> 0.762 vs 0.783 exact (the pair's group is output
  from frame 12, 15 before, 13 on exact boxes; within 0.10 now); hotel still 0.300 -> 0.000 vs
  0.235 exact (beyond). hotel still is REGROUP's crowd mode: with the standing people now
  reported from their second frame, the largest D_w-connected cluster reaches eta = 4 in
  26 frames (14 before), among them every frame of the true pair 174 + 175 (8-13, 16-17);
  crowded, each person keeps the group it held most often over the last 10 frames, which it
  has not held yet, so no group is reported. The exact boxes (everyone visible) meet the same
  rule: they find the pair in 2 of its 14 group-frames. The per-frame grouping on the
  reported tracks does contain it (174 + 175 or 174 + 175 + 179 in frames 8-11 and 16-17).
- Pooled over all scenes (159 true group-frames), depth_sort group F1 0.793 vs 0.777 on exact
  boxes at 960 and 0.724 vs 0.777 at 640; per scene within 0.10 on 4 of 5 at 960 and 3 of 5
  at 640 (hotel still; zara01 still: the far people are missed at 640).

## Follow-up 6: a pair that forms inside a crowd is grouped (this table)

- groups.crowd (defect): in crowded mode (CIF >= eta) a person keeps the group label it held
  most often over the last T frames; frames without a group counted as a label, so a person
  with no group history kept "no group" and a pair that formed inside a crowd was never
  reported (hotel still, follow-up 5: the true pair 174 + 175 crowded in all its frames, no
  group in the whole run). Frames without a group no longer count, as in the authors' code
  (a person without a group history keeps the per-frame grouping).
- Checked on bench/groups.py, all annotated frames of the three scenes (not these windows):
  image-space REGROUP F1 (T = 2/3), still / moving camera, eth 0.610 / 0.583 -> 0.639 / 0.640,
  hotel 0.668 / 0.609 -> 0.629 / 0.638, zara01 0.561 / 0.684 -> 0.696 / 0.730; recall up and
  precision down everywhere (still: eth 0.653 -> 0.611, hotel 0.626 -> 0.525, zara01 0.839 ->
  0.802); group-track MOTA with true ids, still: eth 0.206 -> 0.144, hotel 0.284 -> 0.135,
  zara01 0.287 -> 0.408. A trade, not a gain everywhere.
- This table: person tracking and target rows identical to follow-up 5. Group F1 at 960,
  exact boxes: eth following 0.783 -> 0.609, hotel still 0.235 -> 0.462; depth_sort: eth
  following 0.762 -> 0.696, hotel still 0.000 -> 0.211 (the true pair in frames 10-11, 41 and
  44; the standing people 180 + 204 near the camera, not an annotated group, grouped in
  46-62, as the exact boxes do in 55-62). Pooled over the scenes, depth_sort 0.730 vs 0.756
  exact at 960 (0.793 vs 0.777 before) and 0.705 vs 0.756 at 640; per scene within 0.10 on
  4 of 5 at 960 (hotel still, gap 0.251) and 3 of 5 at 640 (hotel still 0.104, zara01 still
  0.159).
"""


def annotate(scene_dir: Path, run_dir: Path, out_png: Path, cfg) -> int:
    """Draw the frame where the target is hidden soonest after the first crossing (or the middle)."""
    from edge_app.sources import open_source

    info = sc.read_scene_json(str(scene_dir))
    target = sc.read_gt_target(str(scene_dir))
    n = info["window"]["frames"]
    hidden = [f for f in sorted(target) if target[f] is None and f > 1]
    want = (hidden[0] - 2) if hidden else n // 2    # just before the first disappearance
    want = max(want, 1)
    gt = read_mot(str(scene_dir / sc.GT_PERSONS))
    rec = sc.read_frames_jsonl(str(run_dir / "frames.jsonl")).get(want - 1, {})
    src = open_source(str(scene_dir / sc.RECORDING), cfg.source)
    img = None
    while (f := src.read()) is not None:
        if f.index == want - 1:
            img = f.bgr.copy()
            break
    src.close()
    if img is None:
        return want
    for r in gt.rows_of(want):
        x, y, w, h = gt.tlwh[r]
        cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), (0, 200, 0), 1)
    tid = (rec.get("target") or {}).get("id")
    for p in rec.get("persons", []):
        if p.get("id") is None:
            continue
        b = [int(v) for v in p["box"]]
        colour = (0, 0, 255) if p["id"] == tid else (255, 128, 0)
        cv2.rectangle(img, tuple(b[:2]), tuple(b[2:]), colour, 3 if p["id"] == tid else 2)
        cv2.putText(img, str(p["id"]), (b[0] + 2, b[1] + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 2)
    for g in rec.get("groups", []):
        b = [int(v) for v in g["box"]]
        cv2.rectangle(img, (b[0] - 3, b[1] - 3), (b[2] + 3, b[3] + 3), (0, 165, 255), 2)
    if target.get(want) is not None:
        b = target[want].astype(int)
        cv2.rectangle(img, (b[0] - 1, b[1] - 1), (b[2] + 1, b[3] + 1), (0, 255, 255), 1)
    cv2.putText(img, f"{info['scene']} {info['camera']} frame {want}", (6, 20), cv2.FONT_HERSHEY_SIMPLEX,
                0.6, (255, 255, 255), 2)
    small = cv2.resize(img, None, fx=FRAME_SCALE, fy=FRAME_SCALE, interpolation=cv2.INTER_AREA)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_png), small, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return want


def diagnose_target(scene_dir: Path, run_dir: Path, cfg, detector) -> dict:
    """Why each frame with the target visible failed: ``no_target_yet`` (none selected),
    ``not_detected`` (no detection at IoU >= 0.5 with the true box), ``not_reported`` (detected
    but no reported track on it: a new track before min_hits), ``lost`` (its track is reported
    but the target is lost: re-ID pending), ``wrong_person``. The detector runs on the
    untracked failures only."""
    from edge_app.eval.groups import box_iou
    from edge_app.sources import open_source

    truth = sc.read_gt_target(str(scene_dir))
    recs = sc.read_frames_jsonl(str(run_dir / "frames.jsonl"))
    px = cfg.eval.target_success_px
    fails, untracked = {}, {}
    for f, gt in sorted(truth.items()):
        if gt is None:
            continue
        rec = recs.get(f - 1, {})
        tgt = rec.get("target") or {}
        persons = {p["id"]: np.asarray(p["box"], float) for p in rec.get("persons", []) if p.get("id") is not None}
        box = persons.get(tgt.get("id"))
        if box is not None and np.hypot(*((box[:2] + box[2:] - gt[:2] - gt[2:]) / 2)) <= px:
            continue
        on_target = [i for i, b in persons.items() if box_iou(gt[None], b[None])[0, 0] >= sc.IOU_MATCH]
        if tgt.get("state", "none") == "none":
            why = "no_target_yet"
        elif not on_target:
            untracked[f] = gt
            continue
        elif tgt.get("id") is None:
            why = "lost"
        else:
            why = "wrong_person"
        fails.setdefault(why, []).append(f)
    if untracked:
        src = open_source(str(scene_dir / sc.RECORDING), cfg.source)
        while (fr := src.read()) is not None:
            if fr.index + 1 in untracked:
                det = detector.detect(fr.bgr, fr.index)
                gt = untracked[fr.index + 1]
                hit = len(det.boxes) and box_iou(gt[None], np.asarray(det.boxes, float))[0].max() >= sc.IOU_MATCH
                fails.setdefault("not_reported" if hit else "not_detected", []).append(fr.index + 1)
        src.close()
    return {k: sorted(v) for k, v in sorted(fails.items())}


def _frames_text(frames: list) -> str:
    """[3, 4, 5, 9] -> '3-5, 9'."""
    out, start = [], None
    for i, f in enumerate(frames):
        if start is None:
            start = f
        if i + 1 == len(frames) or frames[i + 1] != f + 1:
            out.append(str(start) if start == f else f"{start}-{f}")
            start = None
    return ", ".join(out)


def _f(v, fmt="{:.3f}") -> str:
    return "-" if v is None else fmt.format(v)


def pooled_f1(rows: list, key: str) -> float:
    """Group F1 (T = 2/3) from matches and group counts summed over runs: 2 m / (detected + true)."""
    m = sum(r[f"groups_matched_23{key}"] for r in rows)
    n = sum(r[f"groups_detected{key}"] + r[f"groups_true{key}"] for r in rows)
    return 2 * m / n if n else 0.0


def markdown(rows: list, scenes: list, meta: dict) -> str:
    lines = ["# Benchmark scenes: whole pipeline on composited ETH/UCY scenes", "",
             f"Command: `{meta['command']}`  ", f"Host: {meta['host']}; wall time {meta['wall_s']:.0f} s.", "",
             "Each scene: real trajectories (ETH/UCY `groups/`), real people (sprite bank: vtest.avi, "
             "bus.jpg, ccf), the target wearing the ccf positives, look-alikes (ccf negatives) nearest "
             f"it and crossing between camera and target. Pipeline at 5 Hz, YOLO11n-pose at {meta['detector_imgsz']} "
             "on CPU, OCBP "
             "target re-ID; the target is selected as the person nearest the image centre at the start.",
             "", "Person MOTA / IDF1 / HOTA: motmetrics / TrackEval at IoU 0.5. grpF1: group F1 at T = 2/3 "
             "of the published groups against the ground truth; grpF1exact: REGROUP on the exact boxes. "
             "target: share of frames with the target visible where the reported target's box centre is "
             "within 50 px of the true one.", "", "```", sc.format_scene_table(rows), "```", ""]
    lines += ["## Scenes", "", "| scene | camera | frames | target id | target occlusions | hidden frames | frame |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for s in scenes:
        lines.append(f"| {s['scene']} | {s['camera']} | {s['frames']} | {s['target_id']} | "
                     f"{s['target_occlusions']} | {s['target_hidden_frames']} | ![](scenes/{s['png']}) |")
    lines += ["", "## Goals (issue 7)", ""]
    ds = [r for r in rows if r["tracker"] == "depth_sort"]
    for r in ds:
        ok_t = r["target_success_rate"] is not None and r["target_success_rate"] >= TARGET_GOAL
        gap = None if r["group_f1_23_exact"] is None or r["group_f1_23"] is None \
            else r["group_f1_23_exact"] - r["group_f1_23"]
        verdict = "undefined: no true group in the window" if gap is None else \
            f"gap {gap:.3f} ({'within' if gap <= GROUP_GAP_GOAL else 'beyond'} {GROUP_GAP_GOAL})"
        lines.append(f"- {r['scene']} {r['camera']}: target {_f(r['target_success_rate'])} "
                     f"({'meets' if ok_t else 'misses'} >= {TARGET_GOAL}); group F1 {_f(r['group_f1_23'])} vs "
                     f"{_f(r['group_f1_23_exact'])} exact ({r['groups_true']} true group-frames), {verdict}")
    lines += ["", "Pooled over the scenes (matches, detected and true groups summed over all their frames). "
              "A scene with 11-14 true group-frames moves its F1 by 0.05-0.1 with one frame; pooled, "
              "the comparison rests on all of them:", ""]
    for tracker in dict.fromkeys(r["tracker"] for r in rows):
        mine = [r for r in rows if r["tracker"] == tracker]
        f1, f1_exact = pooled_f1(mine, ""), pooled_f1(mine, "_exact")
        gap = f1_exact - f1
        lines.append(f"- {tracker}: group F1 {f1:.3f} vs {f1_exact:.3f} exact over "
                     f"{sum(r['groups_true'] for r in mine)} true group-frames, gap {gap:.3f} "
                     f"({'within' if gap <= GROUP_GAP_GOAL else 'beyond'} {GROUP_GAP_GOAL})")
    diag = [s for s in scenes if s.get("target_failures") is not None]
    if diag:
        lines += ["", "## Where the depth_sort run loses the target", "",
                  "Frames (1-based) with the target visible and the reported target's centre more than "
                  "50 px away, by cause (`diagnose_target`).", "",
                  "| scene | camera | visible | failed | cause: frames |", "| --- | --- | --- | --- | --- |"]
        for s in diag:
            causes = "; ".join(f"{k} {len(v)}: {_frames_text(v)}" for k, v in s["target_failures"].items())
            lines.append(f"| {s['scene']} | {s['camera']} | {s['target_visible_frames']} | "
                         f"{sum(len(v) for v in s['target_failures'].values())} | {causes or '-'} |")
    lines += ["", FINDINGS.strip()]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["eth", "hotel", "zara01"])
    ap.add_argument("--cameras", nargs="+", default=["still", "following"])
    ap.add_argument("--trackers", nargs="+", default=["sort", "bytetrack", "depth_sort", "appearance"])
    ap.add_argument("--config", default=None, help="YAML config over the defaults (e.g. a detector profile)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", default=None, help="where scenes and runs go (default: cache_dir/scenes-bench)")
    ap.add_argument("--results", default=str(RESULTS))
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    s = sc.scenes_settings(cfg)
    work = Path(args.work or Path(cfg.export.cache_dir).expanduser() / "scenes-bench")
    results = Path(args.results)
    t_start = time.time()
    bank = load_or_build_bank(cfg, s, lambda: bank_assets(cfg, s, str(DATA / "reid" / "ccf")))
    vtest = vtest_video(cfg)
    rows, scene_rows = [], []
    detector = None
    for name in args.scenes:
        for camera in args.cameras:
            d = work / f"{name}-{camera}"
            t0 = time.time()
            info = make_scene_files(str(DATA / "groups" / name), camera, args.seed, str(d), cfg, bank=bank,
                                    vtest_video=vtest)
            make_s = time.time() - t0
            for tracker in args.trackers:
                t0 = time.time()
                fig = sc.eval_scene(str(d), cfg, tracker=tracker, out_dir=str(d / f"run-{tracker}"),
                                   runner=run_pipeline)
                fig["wall_s"] = round(time.time() - t0, 1)
                for key, g in (("", fig["groups"]), ("_exact", fig["groups_exact_boxes"])):
                    fig |= {f"groups_detected{key}": g["detected_groups"], f"groups_true{key}": g["true_groups"],
                            f"groups_matched_23{key}": g["matched_23"]}
                rows.append(fig)
                print(sc.format_scene_table(fig).splitlines()[-1], f"({fig['wall_s']} s)", flush=True)
            png = f"{name}-{camera}.png"
            run = d / ("run-depth_sort" if "depth_sort" in args.trackers else f"run-{args.trackers[0]}")
            frame = annotate(d, run, results / "scenes" / png, cfg)
            failures = None
            if "depth_sort" in args.trackers:
                if detector is None:
                    detector = PoseDetector(cfg.export.models_dir, cfg.detector, cfg.inference)
                failures = diagnose_target(d, d / "run-depth_sort", cfg, detector)
            visible = sum(1 for b in sc.read_gt_target(str(d)).values() if b is not None)
            scene_rows.append({"scene": name, "camera": camera, "frames": info["window"]["frames"],
                               "target_id": info["target_id"], "target_occlusions": info["target_occlusions"],
                               "target_hidden_frames": info["target_hidden_frames"], "png": png,
                               "annotated_frame": frame, "make_s": round(make_s, 1),
                               "crossers": info["crossers"], "window": info["window"],
                               "target_visible_frames": visible, "target_failures": failures})
    meta = {"command": "python bench/scenes.py " + " ".join(sys.argv[1:] if argv is None else argv),
            "host": f"{platform.node()} {platform.machine()} {platform.processor() or ''}".strip(),
            "wall_s": time.time() - t_start, "detector_imgsz": cfg.detector.imgsz, "bank_sources": bank.sources,
            "bank_identities": {k: len(v) for k, v in sorted(bank.identities.items())}}
    results.mkdir(parents=True, exist_ok=True)
    slim = [{k: v for k, v in r.items() if not isinstance(v, dict)} for r in rows]
    (results / "scenes.json").write_text(json.dumps({"meta": meta, "scenes": scene_rows, "runs": slim,
                                                     "goals": {"target_success_rate": TARGET_GOAL,
                                                               "group_f1_gap": GROUP_GAP_GOAL}},
                                                    indent=1, default=float))
    (results / "scenes.md").write_text(markdown(slim, scene_rows, meta))
    print(sc.format_scene_table(slim))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
