"""``edge-app eval {mot,groups,target,scenes}``: the arguments and the command (scores from
edge_app.eval and edge_app.runtime; this layer only prints and writes what they return)."""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from edge_app.config import load_config


def _print_json_or_table(figures: dict, table: str, json_path: str | None, plot=None) -> None:
    """The table; with ``--json`` the figures and, where ``plot`` draws them, PNGs beside."""
    print(table)
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(figures, indent=2) + "\n")
        print(f"wrote {json_path}")
        if plot is not None:
            from edge_app.cli_plots import write_eval_plots

            for line in write_eval_plots(plot, figures, json_path):
                print(line)


def add_eval_parser(sub, add_config) -> None:
    """The ``eval`` subcommand and its four kinds."""
    ev = sub.add_parser("eval", help="evaluation: mot | groups | target | scenes")
    evs = ev.add_subparsers(dest="what", required=True)
    _add_mot_parser(evs, add_config)
    g = evs.add_parser("groups", help="group detection P/R/F1 and group tracking on ETH/UCY")
    add_config(g)
    g.add_argument("--scene", required=True, help="folder with obsmat.txt and groups.txt")
    g.add_argument("--method", default="regroup", choices=["regroup", "regroup-metric", "ncuts", "stsc"])
    g.add_argument("--camera", default="still", choices=["still", "moving"])
    g.add_argument("--json")
    _add_target_parser(evs, add_config)
    sc = evs.add_parser("scenes", help="the whole pipeline on a made benchmark scene")
    add_config(sc)
    sc.add_argument("--scene", required=True)
    sc.add_argument("--tracker", default=None)
    sc.add_argument("--json")
    ev.set_defaults(func=cmd_eval)


def _add_mot_parser(evs, add_config) -> None:
    m = evs.add_parser("mot", help="CLEAR MOT / IDF1 / HOTA on MOT15 sequences")
    add_config(m)
    m.add_argument("--seq", nargs="+", required=True, help="MOT15 sequence folders (det/, gt/)")
    m.add_argument("--tracker", default=None,
                   help="sort|bytetrack|depth_sort|appearance, or file (default: the config's tracking.tracker)")
    m.add_argument("--video", nargs="+", help="one video per --seq (video frame k = gt frame k+1): run the "
                   "whole pipeline on it; default: <DIR>/<name>.mp4 where present (PETS09-S2L1: vtest.avi)")
    m.add_argument("--det-txt", action="store_true", help="track det/det.txt even where a video is present")
    m.add_argument("--max-frames", type=int, default=None, help="video: score only the first N frames")
    m.add_argument("--frames-jsonl", nargs="+", help="score finished runs instead (one frames.jsonl per --seq, "
                   "of that sequence's video, e.g. out/demo/frames.jsonl)")
    m.add_argument("--timing", nargs="+", help="with --frames-jsonl: their timing.json (Hz, deadline misses)")
    m.add_argument("--fps", type=float, default=None,
                   help="frame rate of sequences without seqinfo.ini (TUD-*: 25); trackers that count "
                        "seconds need it")
    m.add_argument("--json")


def _add_target_parser(evs, add_config) -> None:
    t = evs.add_parser("target", help="target re-ID: per-identity protocol on a MOT sequence (--seq), "
                                      "ccf one-class protocol (--ccf) or a finished run on a made scene")
    add_config(t)
    t.add_argument("--seq", help="MOT-layout sequence (seqinfo.ini, gt/gt.txt): every identity with "
                                 ">= --min-frames visible frames is followed from its first sighting")
    t.add_argument("--video", help="--seq: the sequence's video (default: the video in the sequence folder)")
    t.add_argument("--ids", type=int, nargs="+", help="--seq: only these gt ids")
    t.add_argument("--min-frames", type=int, default=50, help="--seq: visible frames an identity needs")
    t.add_argument("--ccf", help="folder of pNN.jpg / nNN-XX.jpg crops")
    t.add_argument("--scene-run", "--sequence", dest="sequence",
                   help="a made scene (or its run folder) with gt/target.txt: score its frames.jsonl")
    t.add_argument("--json")


def cmd_eval(args) -> int:
    cfg = load_config(args.config)
    if args.what == "mot":
        try:
            figures, table = _eval_mot(args, cfg)
        except (ValueError, OSError) as e:   # bad files, folders or arguments: one line
            print(f"edge-app eval mot: {e}", file=sys.stderr)
            return 2
        _print_json_or_table(figures, table, args.json, plot="mot")
    elif args.what == "groups":
        from edge_app.eval.groups import eval_groups, format_groups_table

        figures = eval_groups(args.scene, args.method, args.camera, cfg)
        _print_json_or_table(figures, format_groups_table(figures), args.json, plot="groups")
    elif args.what == "target":
        figures_table = _eval_target(args, cfg)
        if figures_table is None:
            print("edge-app eval target: give --seq DIR, --ccf DIR or --scene-run DIR", file=sys.stderr)
            return 2
        _print_json_or_table(*figures_table, args.json)
    elif args.what == "scenes":
        from edge_app.eval.scenes import eval_scene, format_scene_table
        from edge_app.runtime.entry import run_pipeline

        figures = eval_scene(args.scene, cfg, tracker=args.tracker, runner=run_pipeline)
        _print_json_or_table(figures, format_scene_table(figures), args.json)
    return 0


def _eval_mot(args, cfg) -> tuple:
    """``(figures, table)``: finished runs (--frames-jsonl), videos through the pipeline, or det.txt."""
    if args.frames_jsonl:
        from edge_app.eval.io import read_frames_jsonl
        from edge_app.eval.mot_video import format_run_table, score_run

        runs = [read_frames_jsonl(p) for p in args.frames_jsonl]
        timings = [json.loads(Path(p).read_text()) for p in args.timing] if args.timing else None
        figures = score_run(args.seq, runs, timings, cfg.runtime.rate_hz)
        figures.setdefault("tracker", cfg.tracking.tracker)   # the run's config (make demo passes it)
        return figures, format_run_table(figures)
    videos = _mot_videos(args, cfg)
    if videos is None:
        from edge_app.eval.mot import eval_mot, format_mot_table

        figures = eval_mot(args.seq, args.tracker or cfg.tracking.tracker, cfg.tracking, fps=args.fps)
        return figures, format_mot_table(figures)
    from edge_app.eval.mot_video import eval_mot_video, format_video_table
    from edge_app.runtime.collect import run_collecting

    figures = eval_mot_video(args.seq, videos, cfg, run_collecting, tracker=args.tracker,
                             max_frames=args.max_frames)
    return figures, format_video_table(figures)


def _eval_target(args, cfg):
    """``(figures, table)`` of the kind asked for, or None when no kind was given."""
    if args.seq:
        from edge_app.eval.target_seq import format_target_seq_table
        from edge_app.runtime.target_eval import eval_target_seq

        figures = eval_target_seq(args.seq, cfg, args.video, args.ids, args.min_frames)
        return figures, format_target_seq_table(figures)
    from edge_app.eval.target import eval_ccf, eval_target_sequence, format_target_table

    if args.ccf:
        figures = eval_ccf(args.ccf, cfg, cfg.export.models_dir)
    elif args.sequence:
        figures = eval_target_sequence(args.sequence, cfg, cfg.export.models_dir)
    else:
        return None
    return figures, format_target_table(figures)


# PETS09-S2L1 is OpenCV's vtest.avi (opencv samples/data): its file comes from the data step's cache
VIDEO_FROM_DATA_STEP = {"PETS09-S2L1": "vtest.avi"}


def _mot_videos(args, cfg):
    """The video of each --seq (None: score det/det.txt). --video gives them in --seq order;
    else a folder's own <DIR>/<name>.mp4, or PETS09-S2L1's vtest.avi from the data step."""
    if args.det_txt:
        return None
    if args.video:
        return list(args.video)
    from edge_app.eval.mot_video import video_of

    found = []
    for d in args.seq:
        name = os.path.basename(os.path.normpath(d))
        cached = os.path.join(os.path.expanduser(cfg.export.cache_dir), "data", VIDEO_FROM_DATA_STEP.get(name, ""))
        found.append(video_of(d) or (cached if name in VIDEO_FROM_DATA_STEP and os.path.isfile(cached) else None))
    if all(v is None for v in found):
        return None
    lacking = [d for d, v in zip(args.seq, found) if v is None]
    if lacking:
        raise ValueError(f"{', '.join(lacking)} has no video (give one --video per --seq, "
                         f"or --det-txt to score det/det.txt for all)")
    return found
