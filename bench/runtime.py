"""Soak benchmark of the 5 Hz runtime: achieved Hz, deadline misses, e2e p95, RSS growth.

Runs the real pipeline (YOLO11n-pose at --imgsz, appearance tracker, REGROUP groups, OCBP
target re-ID with its worker threads, frames.jsonl output) on vtest.avi replayed in real
time (``runtime.realtime: true``, the file looped at its own 10 fps), for --seconds.
A target is chosen over the control socket (the first confirmed person) and chosen again
whenever none is followed for 20 s, so re-ID and training work for the whole run.

    .venv/bin/python bench/runtime.py --seconds 300        # the 5-minute figure
    .venv/bin/python bench/runtime.py --seconds 30         # quick check

Writes bench/results/runtime.json and runtime.md. Goals (issue 6): 5.0 Hz with < 1 %
deadline misses at 640 on the CPU it runs on; RSS growth < 5 % from start to end.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from edge_app.config import load_config  # noqa: E402
from edge_app.runtime.control import control_request  # noqa: E402
from edge_app.runtime.host import host_info, rss_mb  # noqa: E402
from edge_app.runtime.pipeline import Pipeline, RunRequest  # noqa: E402

RESULTS = ROOT / "bench" / "results"
WARMUP_S = 10.0        # RSS "start" is read after this (models warm, first frames through)
RESELECT_AFTER_S = 20.0


def find_video(arg: str | None) -> Path:
    """--source, else vtest.avi from the cache (fetched from Debian's opencv-doc if missing)."""
    if arg:
        return Path(arg)
    from export.data import vtest_path

    return vtest_path(load_config().export.cache_dir)


def drive_target(endpoint: str, stop: threading.Event, log: list) -> None:
    """Select the first confirmed person; select again after RESELECT_AFTER_S without one."""
    without_since = time.monotonic()
    while not stop.wait(0.5):
        try:
            reply = control_request(endpoint, "status", timeout_s=5.0)
        except TimeoutError:
            continue
        if not reply.get("ok"):      # the loop was busy or has ended
            continue
        st = reply["status"]
        tgt = st.get("target") or {}
        if tgt.get("state") in ("tracking", "reidentified"):
            without_since = time.monotonic()
            continue
        if tgt.get("state") == "lost" and time.monotonic() - without_since < RESELECT_AFTER_S:
            continue
        ids = st.get("person_ids") or []
        if ids:
            try:
                r = control_request(endpoint, "set_target", id=ids[0], timeout_s=5.0)
            except TimeoutError:
                continue
            log.append({"t": round(time.monotonic(), 1), "id": ids[0], "ok": r.get("ok"),
                        "error": r.get("error")})
            without_since = time.monotonic()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=300.0)
    ap.add_argument("--source", default=None, help="video (default: vtest.avi)")
    ap.add_argument("--config", default=None)
    ap.add_argument("--imgsz", type=int, default=640)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--render", metavar="JSON", help="only re-render runtime.md from a runtime.json")
    a = ap.parse_args()
    if a.render:
        r = json.loads(Path(a.render).read_text())
        r.update(rss_figures(r))
        Path(a.render).write_text(json.dumps(r, indent=1))
        Path(a.render).with_suffix(".md").write_text(render_md(r))
        print(render_md(r))
        return 0
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    video = find_video(a.source)
    cfg = load_config(a.config, overrides={
        "source": {"uri": str(video), "loop": True},
        "detector": {"imgsz": a.imgsz},
        "runtime": {"realtime": True, "rate_hz": 5.0, "control_endpoint": "tcp://127.0.0.1:*",
                    "log_every_s": 30.0},
        "groups": {"enabled": True},
        "reid": {"enabled": True},
        "outputs": {"jsonl": True},
    })
    with tempfile.TemporaryDirectory(prefix="edge_app_bench_") as tmp:
        req = RunRequest(source_uri=str(video), out_dir=tmp, max_seconds=a.seconds,
                         control_endpoint=cfg.runtime.control_endpoint)
        pipe = Pipeline.from_config(cfg, req)
        endpoint = pipe.control.endpoint
        rss_series, selections = [], []
        stop = threading.Event()
        t_start = time.monotonic()

        def sample_rss():
            while not stop.wait(5.0):
                rss_series.append((round(time.monotonic() - t_start, 1), round(rss_mb(), 1)))

        threads = [threading.Thread(target=sample_rss, daemon=True),
                   threading.Thread(target=drive_target, args=(endpoint, stop, selections), daemon=True)]
        for t in threads:
            t.start()
        try:
            s = pipe.run()
        finally:
            stop.set()
        lines = sum(1 for _ in open(Path(tmp) / "frames.jsonl"))
    rss_start = rss_at(rss_series, WARMUP_S) or s["rss_mb_start"]
    rss_end = s["rss_mb"]
    growth = 100.0 * (rss_end - rss_start) / rss_start
    stages = {k: {q: v.get(q) for q in ("n", "mean", "p50", "p95", "max")} for k, v in s["stages"].items()}
    res = {
        "source": str(video.name), "seconds": a.seconds, "imgsz": a.imgsz,
        "tracker": cfg.tracking.tracker, "groups": cfg.groups.enabled, "reid": cfg.reid.enabled,
        "providers": s["providers"], "host": {k: host_info()[k] for k in ("cpu", "cpu_count", "gpus")},
        "load_avg_1m_end": round(os.getloadavg()[0], 2),
        "rate_hz": s["rate_hz"], "achieved_hz": s["achieved_hz"], "frames": s["frames"],
        "jsonl_lines": lines, "deadline_misses": s["deadline_misses"],
        "deadline_miss_rate": s["deadline_miss_rate"], "dropped_frames": s["dropped_frames"],
        "e2e_p50_ms": s["e2e_latency"]["p50"], "e2e_p95_ms": s["e2e_latency"]["p95"],
        "rss_mb_start": rss_start, "rss_mb_end": rss_end, "rss_growth_pct": round(growth, 2),
        "rss_series": rss_series, "stages": stages,
        "train_steps_per_s": s["train_steps_per_s"], "worker_queue_lag": s["worker_queue_lag"],
        "target_selections": selections,
        "target_workers": {k: s["workers"].get(k) for k in ("state", "model_ready", "degraded",
                                                             "reidentifications", "train_status")},
        "goals": {"hz_5_with_lt_1pct_misses": s["achieved_hz"] >= 4.95 and s["deadline_miss_rate"] < 0.01,
                  "rss_growth_lt_5pct": growth < 5.0},
    }
    res.update(rss_figures(res))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "runtime.json").write_text(json.dumps(res, indent=1))
    (out / "runtime.md").write_text(render_md(res))
    print(render_md(res))
    return 0


def rss_at(series: list, t: float):
    """The first RSS sample at or after ``t`` seconds."""
    return next((mb for ts, mb in series if ts >= t), None)


def rss_figures(r: dict) -> dict:
    """Growth from the 10 s and the 60 s sample (after the workers' first steps) to the end,
    and the slope over the second half of the run (a leak keeps rising there)."""
    series, end = r["rss_series"], r["rss_mb_end"]
    at60 = rss_at(series, 60.0)
    half = [(t, mb) for t, mb in series if t >= r["seconds"] / 2]
    slope = None
    if len(half) >= 2 and half[-1][0] > half[0][0]:
        slope = 60.0 * (half[-1][1] - half[0][1]) / (half[-1][0] - half[0][0])
    return {"rss_mb_60s": at60,
            "rss_growth_from_60s_pct": None if not at60 else round(100.0 * (end - at60) / at60, 2),
            "rss_slope_second_half_mb_per_min": None if slope is None else round(slope, 3)}


def render_md(r: dict) -> str:
    f = rss_figures(r)
    g60 = "-" if f["rss_growth_from_60s_pct"] is None else f"{f['rss_growth_from_60s_pct']:+.2f} %"
    rows = "\n".join(f"| {k} | {v['n']} | {v['mean']} | {v['p50']} | {v['p95']} | {v['max']} |"
                     for k, v in r["stages"].items() if v.get("n"))
    g = r["goals"]
    return f"""# Runtime soak: {r['seconds']:.0f} s on {r['source']} at {r['imgsz']} (realtime, 5 Hz)

Host: {r['host']['cpu']} x{r['host']['cpu_count']} ({', '.join(r['host']['gpus']) or 'no GPU'}),
providers {', '.join(r['providers'])}; tracker {r['tracker']}, groups {r['groups']}, target re-ID {r['reid']};
1-min load average at the end {r['load_avg_1m_end']} (the machine is shared).

| figure | value | goal |
| --- | --- | --- |
| achieved Hz | {r['achieved_hz']:.3f} | 5.0 |
| deadline misses | {r['deadline_misses']} of {r['frames']} ({100 * r['deadline_miss_rate']:.2f} %) | < 1 % |
| dropped frames (camera-rate replay, by design) | {r['dropped_frames']} | - |
| e2e latency p50 / p95 | {r['e2e_p50_ms']} / {r['e2e_p95_ms']} ms | - |
| RSS start (after {WARMUP_S:.0f} s) / end | {r['rss_mb_start']} / {r['rss_mb_end']} MB ({r['rss_growth_pct']:+.2f} %) | < 5 % |
| RSS at 60 s / growth from there to the end | {f['rss_mb_60s']} MB / {g60} | < 5 % |
| RSS slope over the second half | {f['rss_slope_second_half_mb_per_min']} MB/min | ~0 |
| training steps/s | {r['train_steps_per_s']:.2f} | - |
| target re-identifications / worker state | {r['target_workers'].get('reidentifications')} / {r['target_workers'].get('state')} | - |
| goals met | Hz+misses: {g['hz_5_with_lt_1pct_misses']}, RSS: {g['rss_growth_lt_5pct']} | |

| stage | n | mean ms | p50 | p95 | max |
| --- | --- | --- | --- | --- | --- |
{rows}
"""


if __name__ == "__main__":
    sys.exit(main())
