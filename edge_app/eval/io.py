"""Readers of the files a made scene and a run leave: scene.json, gt/*.txt|json, frames.jsonl.

Errors name the file and line. The names of those files are here too, so the scene
maker, the scorers and the benches agree on them.
"""
from __future__ import annotations

import json
import logging
import os
from typing import Optional

import numpy as np

SCENE_FILE, RECORDING, VIDEO = "scene.json", "scene.mcap", "video.mp4"
GT_PERSONS, GT_GROUPS, GT_TARGET = "gt/persons.txt", "gt/groups.json", "gt/target.txt"

log = logging.getLogger(__name__)


def read_scene_json(scene_dir: str) -> dict:
    path = os.path.join(scene_dir, SCENE_FILE)
    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, ValueError) as e:
        raise FileNotFoundError(f"{path}: not a made scene ({e})") from None


def read_gt_groups(scene_dir: str) -> dict[int, list]:
    """frame -> [(group id, member ids)]."""
    path = os.path.join(scene_dir, GT_GROUPS)
    with open(path) as fh:
        data = json.load(fh)
    try:
        return {int(f["frame"]): [(int(g["id"]), [int(m) for m in g["members"]]) for g in f["groups"]]
                for f in data["frames"]}
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path}: bad groups file ({e})") from None


def read_gt_target(scene_dir: str) -> dict[int, Optional[np.ndarray]]:
    """frame -> target box x1 y1 x2 y2, or None when it is not visible."""
    path = os.path.join(scene_dir, GT_TARGET)
    out = {}
    with open(path) as fh:
        for no, line in enumerate(fh, 1):
            parts = [p for p in line.strip().split(",")]
            if not parts or parts == [""]:
                continue
            try:
                f = int(parts[0])
                vals = [float(p) for p in parts[1:] if p != ""]
            except ValueError:
                raise ValueError(f"{path}:{no}: bad row {line.strip()!r}") from None
            if vals and len(vals) != 4:
                raise ValueError(f"{path}:{no}: expected frame,x,y,w,h or frame, got {line.strip()!r}")
            out[f] = None if not vals else np.array([vals[0], vals[1], vals[0] + vals[2], vals[1] + vals[3]])
    return out


def read_frames_jsonl(path: str) -> dict[int, dict]:
    """frame index -> record of the last run in frames.jsonl (errors name the line).

    A run into a folder that already holds results appends to its frames.jsonl (nothing
    recorded is dropped), so one file may hold several runs, each counting frames from 0: a
    frame index that does not increase starts a new run. Only the last run is returned (a
    shorter rerun must not be scored with an earlier run's later frames), with a warning."""
    out: dict[int, dict] = {}
    runs, run_line, last = 1, 1, None
    with open(path) as fh:
        for no, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                k = int(rec["frame"])
            except (ValueError, KeyError, TypeError) as e:
                raise ValueError(f"{path}:{no}: not a frames.jsonl record ({e})") from None
            if last is not None and k <= last:
                out, runs, run_line = {}, runs + 1, no
            last = k
            out[k] = rec
    if runs > 1:
        log.warning("%s holds %d runs one after another: the last one (from line %d) is read", path, runs, run_line)
    return out
