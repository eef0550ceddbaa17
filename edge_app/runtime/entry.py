"""Entry points over the main loop: ``edge-app run`` (:func:`run_pipeline`) and ``edge-app
profile`` (:func:`profile_pipeline`, :func:`format_profile`)."""
from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Optional

from edge_app.runtime.clock import REAL_CLOCK, Clock
from edge_app.runtime.host import host_info
from edge_app.runtime.pipeline import Pipeline, RunRequest, Stages
from edge_app.runtime.timing import LOOP_STAGES


def run_pipeline(cfg, source_uri: str, out_dir: str, max_frames: Optional[int] = None,
                 save_video: bool = False, record_path: Optional[str] = None,
                 max_seconds: Optional[float] = None, foxglove_port: Optional[int] = None,
                 plots: bool = False) -> dict:
    """``edge-app run``: DIR/frames.jsonl + DIR/timing.json (+ the annotated video, recording,
    with ``plots`` latency.png and rate.png). SIGTERM/SIGINT end the run cleanly with
    everything written so far."""
    from edge_app.runtime.systemd import install_stop_signals, restore_signals

    endpoint = cfg.runtime.control_endpoint if cfg.runtime.control_in_run else ""
    req = RunRequest(source_uri=source_uri, out_dir=out_dir, max_frames=max_frames,
                     max_seconds=max_seconds, save_video=save_video, record_path=record_path,
                     control_endpoint=endpoint, foxglove_port=foxglove_port, plots=plots)
    stop = threading.Event()
    old = install_stop_signals(stop)
    try:
        pipe = Pipeline.from_config(cfg, req)
        return pipe.run(stop)
    finally:
        restore_signals(old)


def profile_pipeline(cfg, source_uri: str, frames: int = 100, warmup: int = 10,
                     json_path: Optional[str] = None, *, stages: Optional[Stages] = None,
                     source=None, clock: Clock = REAL_CLOCK) -> dict:
    """``edge-app profile``: ``frames`` frames after ``warmup``, no files written; the report
    has the foundation keys (hz, providers, stages) plus deadline_miss_rate, e2e_p95_ms,
    dropped_frames, rss_mb, the precision/input size of each model and the host."""
    req = RunRequest(source_uri=source_uri, out_dir=None, max_frames=frames, warmup_frames=warmup)
    pipe = Pipeline.from_config(cfg, req, stages=stages, source=source, clock=clock)
    s = pipe.run()
    report = {
        "hz": s["achieved_hz"],
        "rate_hz": s["rate_hz"],
        "budget_ms": s["budget_ms"],
        "frames": s["frames"],
        "warmup_frames": warmup,
        "mode": s["mode"],
        "providers": s["providers"],
        "sessions": s["sessions"],
        "input_size": cfg.detector.imgsz,
        "unreadable_frames": s["unreadable_frames"],
        "precision": sorted({x["precision"] for x in s["sessions"]}),
        "stages": s["stages"],
        "e2e_latency": s["e2e_latency"],
        "deadline_misses": s["deadline_misses"],
        "deadline_miss_rate": s["deadline_miss_rate"],
        "e2e_p95_ms": s["e2e_latency"]["p95"],
        "dropped_frames": s["dropped_frames"],
        "rss_mb": s["rss_mb"],
        "rss_mb_start": s["rss_mb_start"],
        "train_steps_per_s": s["train_steps_per_s"],
        "worker_queue_lag": s["worker_queue_lag"],
        "host": host_info(),
        "source": s["source"],
        "samples": pipe.timing.samples(),
    }
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(report, indent=1, allow_nan=False))
    return report


def format_profile(report: dict) -> str:
    """The Table II-style text report (ms per stage and share of the loop's budget)."""
    budget = report["budget_ms"]
    host = report.get("host") or {}
    lines = [f"edge_app profile: {report['frames']} frames after {report['warmup_frames']} warm-up "
             f"({report['mode']}), source {report['source']['name']}",
             f"host: {host.get('cpu', '?')} x{host.get('cpu_count', '?')}"
             + (f", GPU {', '.join(host['gpus'])}" if host.get("gpus") else ", no NVIDIA GPU")]
    j = host.get("jetson")
    if j:
        lines.append(f"jetson: {j.get('model')} | {j.get('l4t')} | power mode {j.get('power_mode')} | "
                     f"cpu {j.get('cpu_mhz')} MHz gpu {j.get('gpu_mhz')} MHz emc {j.get('emc_mhz')} MHz")
    for sess in report["sessions"]:
        shapes = ", ".join(f"{k}{v}" for k, v in sess.get("input_shapes", {}).items())
        lines.append(f"model {sess['model']}: {sess['precision']} on {'+'.join(sess['providers'])} "
                     f"input {shapes}")
    lines.append(f"detector input size {report['input_size']}; budget {budget:.0f} ms "
                 f"({report['rate_hz']:g} Hz)")
    hdr = f"{'stage':<9}{'n':>6}{'mean':>9}{'std':>8}{'min':>8}{'p50':>8}{'p95':>8}{'p99':>8}{'max':>8}{'budget%':>9}"
    lines += ["", hdr, "-" * len(hdr)]
    order = list(LOOP_STAGES) + ["reid", "train"]
    names = [n for n in order if n in report["stages"]] + \
            [n for n in report["stages"] if n not in order]
    for name in names:
        s = report["stages"][name]
        if not s.get("n"):
            continue
        share = "" if name in ("reid", "train") else f"{100.0 * s['mean'] / budget:8.1f}%"
        lines.append(f"{name:<9}{s['n']:>6}{s['mean']:>9.2f}{s['std']:>8.2f}{s['min']:>8.2f}"
                     f"{s['p50']:>8.2f}{s['p95']:>8.2f}{s['p99']:>8.2f}{s['max']:>8.2f}{share:>9}")
    e = report["e2e_latency"]
    if e.get("n"):
        lines.append(f"{'e2e':<9}{e['n']:>6}{e['mean']:>9.2f}{e['std']:>8.2f}{e['min']:>8.2f}"
                     f"{e['p50']:>8.2f}{e['p95']:>8.2f}{e['p99']:>8.2f}{e['max']:>8.2f}")
    lines += ["", f"achieved {report['hz']:.2f} Hz, deadline misses {report['deadline_misses']} "
              f"({100 * report['deadline_miss_rate']:.2f} %), dropped frames {report['dropped_frames']}, "
              f"RSS {report['rss_mb']:.0f} MB"]
    lag = report.get("worker_queue_lag") or {}
    if report.get("train_steps_per_s") is not None:
        rl = lag.get("reid_lag_ms_p95")
        lines.append(f"training {float(report['train_steps_per_s']):.1f} steps/s; worker lag: re-ID p95 "
                     f"{'-' if rl is None else f'{rl:.0f} ms'}, training samples pending "
                     f"{lag.get('train_samples_pending')}, output frames pending "
                     f"{lag.get('output_frames_pending')}")
    return "\n".join(lines)
