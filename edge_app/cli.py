"""``edge-app``: parses arguments and config, then calls the library / runtime.

Commands: run, profile, serve, export, record, eval {mot,groups,target,scenes}, scenes make,
control, config. Errors the user can fix print one line naming the file, key or port and
what to do; exit codes (edge_app/runtime/exit_codes.py, README "Exit codes"): 0 success,
1 runtime failure, 2 usage, 66 missing input, 78 configuration.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from edge_app import __version__
from edge_app.cli_control import add_control_parser
from edge_app.cli_eval import add_eval_parser
from edge_app.config import ConfigError, dump_defaults, load_config
from edge_app.runtime.exit_codes import (  # noqa: F401 (run_failure: the CLI's, for tests)
    CONFIG, OK, RunFailed, exit_code_for, is_user_fixable, run_failure)

log = logging.getLogger("edge_app")


def _config(args, overrides: dict | None = None):
    return load_config(getattr(args, "config", None), overrides)


# --------------------------------------------------------------------------- commands

RESULT_FILES = ("frames.jsonl", "results.mcap", "timing.json", "annotated.webm", "annotated.mp4", "annotated.avi")


def cmd_run(args) -> int:
    from edge_app.runtime.entry import run_pipeline

    over = {}
    if args.tracker:
        over["tracking"] = {"tracker": args.tracker}
    if args.target is not None:
        over["reid"] = {"selection": {"mode": "id", "track_id": args.target}}
    cfg = _config(args, over)
    held = [n for n in RESULT_FILES if (Path(args.out) / n).exists()]
    if held and not args.force:
        print(f"edge-app run: {args.out} already holds results ({', '.join(held)}); choose another "
              "--out or pass --force (earlier files are kept: frames.jsonl is appended to, "
              "results.mcap kept as results.mcap.<N>)", file=sys.stderr)
        return 2
    summary = run_pipeline(cfg, args.source or cfg.source.uri, args.out, args.max_frames,
                           args.save_video or cfg.outputs.save_video, args.record,
                           foxglove_port=args.foxglove, plots=True)
    print(json.dumps(summary, indent=2))
    why = run_failure(summary)
    if why:
        raise RunFailed(f"{why}; what was processed is in {args.out}")
    return OK


def cmd_profile(args) -> int:
    from edge_app.runtime.entry import format_profile, profile_pipeline

    cfg = _config(args)
    json_path = args.json or str(Path(args.out) / "profile.json")
    report = profile_pipeline(cfg, args.source or cfg.source.uri, args.frames, args.warmup, json_path)
    print(format_profile(report))
    print(f"wrote {json_path}")
    from edge_app.runtime.timing_plots import write_timing_plots

    written = write_timing_plots(report.get("samples") or {}, Path(json_path).parent, cfg.runtime.rate_hz,
                                 prefix=Path(json_path).stem + "_",
                                 title=f"per-stage latency, {report['frames']} frames")
    from edge_app import plots

    for p in written:
        print(f"wrote {p}")
    if not written and not plots.available():
        print(plots.HINT)
    if not report.get("frames"):
        raise RunFailed(f"{report['source'].get('name') or 'the source'} gave no frames")
    return OK


def cmd_serve(args) -> int:
    from edge_app.runtime.service import EX_CONFIG, serve

    over = {}
    if args.foxglove is not None:   # --foxglove [PORT]: the server, on the config's port unless given
        over["outputs"] = {"foxglove": dict({"enabled": True}, **({} if args.foxglove < 0 else {"port": args.foxglove}))}
    try:
        cfg = _config(args, over)
    except ConfigError as e:
        # systemd: RestartPreventExitStatus=78 fails the unit at once, with this reason
        print(f"edge-app serve: {e}", file=sys.stderr)
        return EX_CONFIG
    return serve(cfg, args.config)


def cmd_export(args) -> int:
    try:
        from export.run import run_export
    except ImportError as e:
        print(f"edge-app export: needs the export extra: pip install 'edge-app[export]' ({e})", file=sys.stderr)
        return CONFIG
    over = {"export": {"models_dir": args.models_dir}} if args.models_dir else {}
    if args.imgsz:
        over["detector"] = {"imgsz": args.imgsz}
    cfg = _config(args, over)
    manifest = run_export(cfg, force=args.force, only=args.only)
    for k, v in manifest.get("report", {}).items():
        print(f"{k}: {v}")
    for m in manifest["models"]:
        kind, par = next(((k, m[f"{k}_parity"]) for k in ("fp16", "int8") if m.get(f"{k}_parity")), (None, None))
        extra = ""
        if par:
            extra = f"  {kind} parity: " + ", ".join(f"{k}={v}" for k, v in par.items() if not isinstance(v, dict))
        print(f"  {m['file']:40s} {m['sha256'][:12]}  {m.get('bytes', 0) / 1e6:6.1f} MB{extra}")
    print(f"manifest: {Path(cfg.export.models_dir) / 'manifest.json'}")
    return 0


def cmd_record(args) -> int:
    from edge_app.sources import open_source
    from edge_app.sources.recording import FrameRecorder

    cfg = _config(args)
    n = 0
    with open_source(args.source or cfg.source.uri, cfg.source) as src, FrameRecorder(args.out) as rec:
        for frame in src:
            rec.write(frame)
            n += 1
            if args.max_frames and n >= args.max_frames:
                break
    print(f"recorded {n} frames to {args.out} (skipped {src.skipped} unreadable)")
    if not n:
        raise RunFailed(f"{src.name}: gave no frames")
    return OK


def cmd_scenes(args) -> int:
    cfg = _config(args)
    from edge_app.cli_scenes import load_or_build_bank, make_scene_files
    from edge_app.eval.scenes import scenes_settings
    from edge_app.eval.sprites import bank_folder
    from export.scene_assets import bank_assets, vtest_video  # fetches/exports on first use

    s = scenes_settings(cfg)
    if args.scenes_cmd == "sprites":
        include_vtest = not args.small
        bank = load_or_build_bank(cfg, s, lambda: bank_assets(cfg, s, args.ccf, include_vtest),
                                  include_vtest=include_vtest, rebuild=args.rebuild)
        print(json.dumps({"folder": str(bank_folder(cfg, s, include_vtest)),
                          "identities": {k: len(v) for k, v in bank.identities.items()}}, indent=2))
        return 0
    # reid/ccf of the data folder that holds groups/<scene>
    ccf = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(args.from_dir))), "reid", "ccf")
    bank = load_or_build_bank(cfg, s, lambda: bank_assets(cfg, s, ccf))
    background = s.background_still if args.camera == "still" else s.background_following
    info = make_scene_files(args.from_dir, args.camera, args.seed, args.out, cfg, bank=bank,
                            vtest_video=vtest_video(cfg) if background == "vtest" else None)
    print(json.dumps(info, indent=2))
    return 0


def cmd_config(args) -> int:
    if args.dump_defaults:
        sys.stdout.write(dump_defaults())
        return 0
    cfg = _config(args)
    import dataclasses

    print(json.dumps(dataclasses.asdict(cfg), indent=2))
    return 0


# --------------------------------------------------------------------------- parser

def build_parser() -> argparse.ArgumentParser:
    # -v/--verbose is accepted before and after the subcommand: every parser knows it, and
    # the sub-parsers' SUPPRESS default keeps a -v given before the subcommand.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help="debug logging")
    p = argparse.ArgumentParser(prog="edge-app", description=__doc__.splitlines()[0],
                                epilog="exit codes: 0 success, 1 runtime failure, 2 usage, 66 missing input "
                                       "(source, model or data file), 78 configuration")
    p.add_argument("-v", "--verbose", action="store_true", default=False, help="debug logging")
    p.add_argument("--version", action="version", version=f"edge-app {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_parser_with(common))

    _add_pipeline_parsers(sub, _add_config)
    _add_model_and_recording_parsers(sub, _add_config)
    add_eval_parser(sub, _add_config)
    _add_scenes_parser(sub, _add_config)
    add_control_parser(sub, _cmd_control)

    cf = sub.add_parser("config", help="print the effective config, or the defaults as YAML")
    _add_config(cf)
    cf.add_argument("--dump-defaults", action="store_true")
    cf.set_defaults(func=cmd_config)
    return p


def _add_config(sp) -> None:
    sp.add_argument("--config", "-c", help="YAML config (defaults: config/default.yaml values)")


def _add_pipeline_parsers(sub, add_config) -> None:
    """run, profile, serve."""
    r = sub.add_parser("run", help="run the pipeline on a source, write frames.jsonl + timing.json")
    add_config(r)
    r.add_argument("--source", "-s", help="video, image folder, camera:N, oak, or .mcap recording")
    r.add_argument("--out", "-o", required=True, help="output folder")
    r.add_argument("--max-frames", type=int, default=None)
    r.add_argument("--save-video", action="store_true", help="also write annotated.webm (VP9, plays in a browser)")
    r.add_argument("--record", help="also record the raw frames to this .mcap")
    r.add_argument("--foxglove", nargs="?", type=int, const=-1, default=None, metavar="PORT",
                   help="serve the run live to Foxglove (WebSocket on outputs.foxglove.host, loopback by "
                        "default; PORT or outputs.foxglove.port; 0 = any free port)")
    r.add_argument("--tracker", choices=["sort", "bytetrack", "depth_sort", "appearance"])
    r.add_argument("--target", type=int, default=None, help="track id of the target person")
    r.add_argument("--force", action="store_true", help="write into an --out that already holds results")
    r.set_defaults(func=cmd_run)

    pr = sub.add_parser("profile", help="per-stage timing table of the pipeline on a source")
    add_config(pr)
    pr.add_argument("--source", "-s")
    pr.add_argument("--frames", type=int, default=100)
    pr.add_argument("--warmup", type=int, default=5, help="frames excluded from the statistics")
    pr.add_argument("--out", "-o", default="out/profile",
                    help="folder of profile.json and the plots (profile_latency.png, profile_rate.png)")
    pr.add_argument("--json", help="write the report here instead (the plots go beside it)")
    pr.set_defaults(func=cmd_profile)

    sv = sub.add_parser("serve", help="run as a systemd service (Type=notify)")
    sv.add_argument("--config", "-c", default="/etc/edge-app/config.yaml")
    sv.add_argument("--foxglove", nargs="?", type=int, const=-1, default=None, metavar="PORT",
                    help="also serve Foxglove's WebSocket on outputs.foxglove.host (loopback), PORT or "
                         "outputs.foxglove.port")
    sv.set_defaults(func=cmd_serve)


def _add_model_and_recording_parsers(sub, add_config) -> None:
    """export, record."""
    ex = sub.add_parser("export", help="export the models to ONNX (FP32 + FP16) and write the manifest")
    add_config(ex)
    ex.add_argument("--models-dir", help="override export.models_dir")
    ex.add_argument("--imgsz", type=int, help="override detector.imgsz")
    ex.add_argument("--force", action="store_true", help="export even when the manifest matches")
    ex.add_argument("--only", nargs="+", choices=["detector", "embedder", "ocbp"])
    ex.set_defaults(func=cmd_export)

    rc = sub.add_parser("record", help="record a source's raw frames (colour, depth, intrinsics) to MCAP")
    add_config(rc)
    rc.add_argument("--source", "-s")
    rc.add_argument("--out", "-o", required=True, help="output .mcap")
    rc.add_argument("--max-frames", type=int, default=None)
    rc.set_defaults(func=cmd_record)


def _add_scenes_parser(sub, add_config) -> None:
    scn = sub.add_parser("scenes", help="benchmark scenes")
    scs = scn.add_subparsers(dest="scenes_cmd", required=True)
    mk = scs.add_parser("make", help="render a scene from ETH/UCY trajectories")
    add_config(mk)
    mk.add_argument("--from", dest="from_dir", required=True, help="scene folder (obsmat.txt, groups.txt)")
    mk.add_argument("--camera", default="still", choices=["still", "following"])
    mk.add_argument("--seed", type=int, default=0)
    mk.add_argument("--out", required=True)
    spb = scs.add_parser("sprites", help="build the sprite bank for benchmark scenes (cached)")
    add_config(spb)
    spb.add_argument("--ccf", default="../shared/data/reid/ccf", help="folder of the ccf crops")
    spb.add_argument("--small", action="store_true", help="ccf + bus/zidane only, no vtest.avi")
    spb.add_argument("--rebuild", action="store_true")
    scn.set_defaults(func=cmd_scenes)


def _parser_with(common):
    """Sub-parsers (and theirs) inherit ``common``'s options."""
    class SubParser(argparse.ArgumentParser):
        def __init__(self, *a, parents=(), **kw):
            super().__init__(*a, parents=[common, *parents], **kw)

        def add_subparsers(self, **kw):
            kw.setdefault("parser_class", SubParser)
            return super().add_subparsers(**kw)
    return SubParser


def _cmd_control(args) -> int:
    from edge_app.cli_control import cmd_control

    return cmd_control(args)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from edge_app.runtime.journal import configure_logging

    configure_logging(args.verbose)   # journald: <prio> prefixes, one entry per traceback
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except Exception as e:  # noqa: BLE001 - user-fixable errors: one line; others: the traceback
        if not is_user_fixable(e):
            raise
        print(f"edge-app {args.command}: {e}", file=sys.stderr)
        return exit_code_for(e)


if __name__ == "__main__":
    sys.exit(main())
