"""What slows the main loop's step while the re-ID workers are busy: the GIL or the CPU?
-> bench/results/reid_contention.{json,md}.

The step of bench/reid.py's emulated 5 Hz loop (detector onnxruntime run + embedder) is
timed with one background load at a time, blocks interleaved in one run:

- ``idle``: nothing else runs;
- ``sleep thread``: a thread that wakes every 1 ms and sleeps again (wake-ups, no work);
- ``numpy thread``: OCBP training steps in a thread, as the trainer worker runs them
  (``max_train_hz``; holds the GIL between numpy calls);
- ``numpy process``: the same steps at the same rate in a subprocess (the same CPU, no GIL);
- ``numpy thread, flat out`` / ``numpy process, flat out``: no rate cap;
- ``numpy thread, switch 0.5 ms``: the thread with ``sys.setswitchinterval(0.0005)`` (a
  thread waiting for the GIL gets it after 0.5 ms instead of 5 ms).

If the GIL were the cause, a thread would cost the step more than a process with the same
work. Usage: python bench/reid_contention.py [--frames 30] [--blocks 3]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from edge_app.config import load_config  # noqa: E402
from edge_app.inference.embedder import Embedder  # noqa: E402
from reid import loop_work, pct  # noqa: E402  (bench/reid.py: the same emulated step)

TRAIN_LOOP = r"""
import sys, time, numpy as np
sys.path.insert(0, {root!r})
from edge_app.config import load_config
from edge_app.reid.ocbp import OnlineTrainer
from edge_app.runtime.worker_threads import cap_blas_threads
cap_blas_threads(1)
cfg = load_config()
rng = np.random.default_rng(0)
tr = OnlineTrainer(1280, cfg.reid.model)
f = rng.normal(0, 1, (2, 6, 1280)).astype(np.float32)
f /= np.linalg.norm(f, axis=2, keepdims=True)
v = np.ones((2, 6), np.float32)
min_dt = {min_dt}
while True:
    t0 = time.perf_counter()
    tr.step(f[0], v[0], f[1], v[1])
    dt = time.perf_counter() - t0
    if dt < min_dt:
        time.sleep(min_dt - dt)
"""


def thread_sched() -> tuple:
    """The calling thread's (on-CPU s, runnable-but-waiting s, voluntary switches) from /proc:
    waiting for the GIL blocks the thread (a voluntary switch, neither on the CPU nor runnable);
    other threads and processes on the cores make it wait runnable."""
    tid = threading.get_native_id()
    with open(f"/proc/self/task/{tid}/schedstat") as f:
        cpu_ns, runq_ns, _ = (int(x) for x in f.read().split())
    with open(f"/proc/self/task/{tid}/status") as f:
        vol = next(int(line.split()[1]) for line in f if line.startswith("voluntary_ctxt_switches"))
    return cpu_ns / 1e9, runq_ns / 1e9, vol


class ThreadLoad:
    """A background thread: training steps (rate-capped at ``hz``, 0 = flat out) or sleeps."""

    def __init__(self, kind: str, hz: float, cfg):
        self.kind, self.hz, self.cfg = kind, hz, cfg
        self.stop = threading.Event()
        self.steps = 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        if self.kind == "sleep":
            while not self.stop.is_set():
                time.sleep(0.001)
            return
        from edge_app.reid.ocbp import OnlineTrainer
        from edge_app.runtime.worker_threads import cap_blas_threads

        cap_blas_threads(1)
        rng = np.random.default_rng(0)
        tr = OnlineTrainer(1280, self.cfg.reid.model)
        f = rng.normal(0, 1, (2, 6, 1280)).astype(np.float32)
        f /= np.linalg.norm(f, axis=2, keepdims=True)
        v = np.ones((2, 6), np.float32)
        min_dt = 1.0 / self.hz if self.hz else 0.0
        while not self.stop.is_set():
            t0 = time.perf_counter()
            tr.step(f[0], v[0], f[1], v[1])
            self.steps += 1
            dt = time.perf_counter() - t0
            if dt < min_dt:
                self.stop.wait(min_dt - dt)

    def start(self):
        self.thread.start()
        time.sleep(0.3)   # its set-up (model build) is not part of the load

    def close(self):
        self.stop.set()
        self.thread.join(2.0)


class ProcessLoad:
    def __init__(self, hz: float):
        code = TRAIN_LOOP.format(root=str(ROOT), min_dt=1.0 / hz if hz else 0.0)
        self.proc = subprocess.Popen([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=str(ROOT)))

    def start(self):
        time.sleep(2.0)   # imports and model build

    def close(self):
        self.proc.terminate()
        self.proc.wait(5.0)


CONDITIONS = {
    "idle": None,
    "sleep thread": ("thread", "sleep", 0),
    "numpy thread": ("thread", "train", None),
    "numpy process": ("process", "train", None),
    "numpy thread, flat out": ("thread", "train", 0),
    "numpy process, flat out": ("process", "train", 0),
    "numpy thread, switch 0.5 ms": ("thread", "train", None, 0.0005),
}


def run(cfg, models: Path, frames: int, blocks: int) -> dict:
    work = loop_work(cfg, models, Embedder(models, cfg.embedder, cfg.inference))[0]
    for _ in range(5):
        work()
    hz = cfg.reid.workers.max_train_hz
    period = 1.0 / cfg.runtime.rate_hz
    ms = {c: [] for c in CONDITIONS}
    split = {c: [] for c in CONDITIONS}   # per frame: on-CPU, runnable, blocked (ms), voluntary switches
    steps = {c: 0 for c in CONDITIONS}
    switch0 = sys.getswitchinterval()
    load0 = os.getloadavg()[0]
    for b in range(blocks):
        for name, spec in CONDITIONS.items():
            load = None
            if spec is not None:
                rate = hz if spec[2] is None else spec[2]
                load = ThreadLoad(spec[1], rate, cfg) if spec[0] == "thread" else ProcessLoad(rate)
                load.start()
                if len(spec) > 3:
                    sys.setswitchinterval(spec[3])
            for _ in range(frames):
                s0 = thread_sched()
                t0 = time.perf_counter()
                work()
                dt = time.perf_counter() - t0
                s1 = thread_sched()
                ms[name].append(dt * 1000.0)
                cpu, runq = (s1[0] - s0[0]) * 1000.0, (s1[1] - s0[1]) * 1000.0
                split[name].append((cpu, runq, dt * 1000.0 - cpu - runq, s1[2] - s0[2]))
                time.sleep(max(period - dt, 0.0))
            sys.setswitchinterval(switch0)
            if load is not None:
                steps[name] += getattr(load, "steps", 0)
                load.close()
            print(f"block {b} {name:<30} p95 {pct(ms[name][-frames:], 95):.1f} ms", flush=True)
    idle95 = pct(ms["idle"], 95)
    rows = {c: {"n": len(v), "p50_ms": pct(v, 50), "p95_ms": pct(v, 95), "mean_ms": float(np.mean(v)),
                "p95_over_idle": pct(v, 95) / idle95, "mean_over_idle": float(np.mean(v) / np.mean(ms["idle"])),
                "thread_steps": steps[c],
                "main_thread_mean": dict(zip(("cpu_ms", "runnable_ms", "blocked_ms", "voluntary_switches"),
                                             np.mean(split[c], axis=0).tolist()))} for c, v in ms.items()}
    return {"frames_per_block": frames, "blocks": blocks, "train_hz": hz, "rows": rows,
            "load_avg": os.getloadavg(), "load_start": load0}


def write_md(fig: dict, path: Path) -> None:
    L = ["# Main-loop step vs background load: GIL or CPU", "",
         f"One run of `python bench/reid_contention.py --frames {fig['frames_per_block']} --blocks {fig['blocks']}` "
         f"({fig['machine']}; 1-min load average {fig['load_start']:.1f} at the start, {fig['load_avg'][0]:.1f} at the end, commit {fig['commit']}). "
         "The step: detector onnxruntime run + embedder (4 boxes), 5 Hz; conditions interleaved in blocks. "
         f"Training steps rate-capped at max_train_hz {fig['train_hz']:.0f} unless flat out.", "",
         "The main thread's time per step (mean) from /proc/self/task/<tid>/schedstat: on the CPU, "
         "runnable but waiting for a core, and the rest, blocked (waiting for the GIL, or for "
         "onnxruntime's pool threads), with its voluntary context switches.", "",
         "| background | frames | p50 ms | p95 ms | mean ms | p95 / idle | mean / idle | main on-CPU ms | "
         "runnable ms | blocked ms | voluntary switches |",
         "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for c, r in fig["rows"].items():
        t = r["main_thread_mean"]
        L.append(f"| {c} | {r['n']} | {r['p50_ms']:.1f} | {r['p95_ms']:.1f} | {r['mean_ms']:.1f} | "
                 f"{r['p95_over_idle']:.3f} | {r['mean_over_idle']:.3f} | {t['cpu_ms']:.1f} | "
                 f"{t['runnable_ms']:.1f} | {t['blocked_ms']:.1f} | {t['voluntary_switches']:.0f} |")
    path.write_text("\n".join(L) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default=str(ROOT / "models"))
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--blocks", type=int, default=3)
    args = ap.parse_args(argv)
    cfg = load_config()
    fig = run(cfg, Path(args.models), args.frames, args.blocks)
    fig["machine"] = f"{os.cpu_count()} cores"
    fig["commit"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                   text=True).stdout.strip()
    out = ROOT / "bench" / "results"
    (out / "reid_contention.json").write_text(json.dumps(fig, indent=2) + "\n")
    write_md(fig, out / "reid_contention.md")
    print((out / "reid_contention.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
