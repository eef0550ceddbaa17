"""Target re-ID benchmark -> bench/results/reid.{json,md}.

1. Ablation like OCBP Fig. 8 on the ccf protocol: full method, no memory management
   (FIFO), three values of delta_sim, no pseudo-negatives; at the default training budget
   and at a short one (30 steps), over several seeds.
2. Training step time (goal <= 10 ms).
3. Re-ID scoring of 10 candidates including part features (goal <= 30 ms), numpy vs
   onnxruntime on the exported graph.
4. Main-loop p95 with both workers busy vs idle (goal: within 10 %), measured in one run,
   blocks interleaved; the loop runs the real detector session when it was exported,
   else the embedder.

   Three conditions: workers idle; busy without the idle gate; busy with it (the default,
   runtime/idle_gate.py: the workers start work only in the loop's idle window).

Usage: python bench/reid.py [--models models] [--quick] [--loop-only] [--frames 60] [--blocks 5]
"""
from __future__ import annotations

import argparse
import json
import os
import threading
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from edge_app.config import config_from_dict, load_config  # noqa: E402
from edge_app.eval.target import ccf_part_features, ccf_protocol, load_ccf  # noqa: E402
from edge_app.inference.embedder import Embedder  # noqa: E402
from edge_app.reid.ocbp import OnlineTrainer, OnnxScorer  # noqa: E402
from edge_app.reid.parts import part_features  # noqa: E402

CCF = ROOT.parent / "shared" / "data" / "reid" / "ccf"
ABLATIONS = {
    "full (delta_sim 0.75)": {},
    "no memory management (FIFO)": {"memory": {"managed": False}},
    "delta_sim 0.65": {"memory": {"delta_sim": 0.65}},
    "delta_sim 0.85": {"memory": {"delta_sim": 0.85}},
    "no pseudo-negatives": {"memory": {"pseudo_negatives": False}},
}
BUDGETS = {"default (300 steps)": {}, "short (30 steps, 1 per sample)":
           {"ccf_train_steps": 30, "workers": {"train_steps_per_sample": 1}}}


def pct(a, q):
    return float(np.percentile(np.asarray(a, np.float64), q))


def merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def ablation(emb, cfg, seeds) -> list:
    feats = ccf_part_features(load_ccf(CCF), emb, cfg.reid.parts)
    rows = []
    for budget, bover in BUDGETS.items():
        for name, over in ABLATIONS.items():
            runs = []
            for seed in seeds[budget]:
                c = config_from_dict({"reid": merge(merge(bover, over), {"model": {"seed": seed}})})
                runs.append(ccf_protocol(feats, c.reid))
            rows.append({"budget": budget, "variant": name, "seeds": len(runs),
                         "accuracy_mean": float(np.mean([r["correct"] / r["total"] for r in runs])),
                         "correct": [r["correct"] for r in runs], "total": runs[0]["total"],
                         "min_positive_score": float(min(r["min_positive_score"] for r in runs)),
                         "max_negative_score": float(max(r["max_negative_score"] for r in runs)),
                         "positives_stored": runs[0]["memory"]["positives"],
                         "negatives_stored": runs[0]["memory"]["negatives"]})
            print(f"  {budget:<32}{name:<30}{rows[-1]['accuracy_mean']:.3f} {rows[-1]['correct']}", flush=True)
    return rows


def train_step_time(cfg, n) -> dict:
    rng = np.random.default_rng(0)
    tr = OnlineTrainer(1280, cfg.reid.model)
    f = rng.normal(0, 1, (2, 6, 1280)).astype(np.float32)
    f /= np.linalg.norm(f, axis=2, keepdims=True)
    v = np.ones((2, 6), np.float32)
    ms = []
    for i in range(n + 10):
        t0 = time.perf_counter()
        tr.step(f[0], v[0], f[1], v[1])
        if i >= 10:
            ms.append((time.perf_counter() - t0) * 1000.0)
    return {"n": n, "p50_ms": pct(ms, 50), "p95_ms": pct(ms, 95), "mean_ms": float(np.mean(ms)), "goal_ms": 10.0}


def scoring_time(cfg, models, n) -> dict:
    import onnxruntime as ort

    from edge_app.inference.manifest import find_model

    rng = np.random.default_rng(1)
    tr = OnlineTrainer(1280, cfg.reid.model)
    w = tr.snapshot()
    maps = np.abs(rng.normal(0, 1, (10, 1280, 8, 4))).astype(np.float32)
    boxes = np.array([[40 + 60 * i, 100, 90 + 60 * i, 400] for i in range(10)], np.float64)
    kps = None
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = cfg.reid.workers.blas_threads
    sess = ort.InferenceSession(str(find_model(models, "ocbp", "fp32").path), opts, providers=["CPUExecutionProvider"])
    onnx = OnnxScorer(sess)
    out = {}
    for backend in ("numpy", "onnxruntime"):
        parts_ms, total_ms = [], []
        for i in range(n + 5):
            t0 = time.perf_counter()
            pf = [part_features(maps[k], boxes[k], kps, (480, 640, 3), cfg.reid.parts) for k in range(10)]
            t1 = time.perf_counter()
            feats, vis = np.stack([p[0] for p in pf]), np.stack([p[1] for p in pf])
            _ = w.score(feats, vis) if backend == "numpy" else onnx.score(w, feats, vis)
            t2 = time.perf_counter()
            if i >= 5:
                parts_ms.append((t1 - t0) * 1000.0)
                total_ms.append((t2 - t0) * 1000.0)
        out[backend] = {"n": n, "parts_p50_ms": pct(parts_ms, 50), "total_p50_ms": pct(total_ms, 50),
                        "total_p95_ms": pct(total_ms, 95), "score_only_p50_ms": pct(np.subtract(total_ms, parts_ms), 50)}
    assert np.allclose(w.score(feats, vis), onnx.score(w, feats, vis), atol=1e-5)
    out["goal_ms"] = 30.0
    out["faster"] = min(("numpy", "onnxruntime"), key=lambda b: out[b]["total_p50_ms"])
    out["ratio_onnxruntime_over_numpy"] = out["onnxruntime"]["total_p50_ms"] / out["numpy"]["total_p50_ms"]
    return out


def _thread_sched(tid) -> tuple:
    """(on-CPU s, runnable s) of one thread of this process (Linux /proc; zeros elsewhere)."""
    try:
        with open(f"/proc/self/task/{tid}/schedstat") as f:
            cpu, runq, _ = (int(x) for x in f.read().split())
        return cpu / 1e9, runq / 1e9
    except (OSError, ValueError):
        return 0.0, 0.0


def loop_work(cfg, models, emb):
    """The emulated loop's step: the detector's onnxruntime run (when exported) + the embedder."""
    import cv2

    from edge_app.inference.manifest import load_manifest
    from edge_app.inference.session import create_session
    from export.weights import wheel_member

    bgr = cv2.imdecode(np.frombuffer(wheel_member("ultralytics==8.4.190", "ultralytics/assets/bus.jpg",
                                                  cfg.export.cache_dir), np.uint8), cv2.IMREAD_COLOR)
    have = {(m["name"], m["precision"]) for m in load_manifest(models)["models"]}
    det = None
    if ("yolo11n-pose", "fp32") in have:
        det, _, _ = create_session(models, "yolo11n-pose", cfg.inference)
        size = cfg.detector.imgsz
        blob = cv2.resize(bgr, (size, size))[:, :, ::-1].transpose(2, 0, 1)[None].astype(np.float32) / 255.0
        feed = {det.get_inputs()[0].name: np.ascontiguousarray(blob)}
    boxes = np.array([[50, 400, 245, 905], [220, 405, 345, 860], [665, 380, 810, 880], [0, 550, 70, 875]], np.float32)

    def frame_work():
        if det is not None:
            det.run(None, feed)
        return emb.embed(bgr, boxes, want_maps=True)

    return frame_work, bgr, boxes, det is not None


LOOP_CONDITIONS = {"idle": None, "busy, gate off": False, "busy, gate on": True}


def _loop_block(cfg, work, cond: str, frames: int, rng) -> tuple:
    """One block of the 5 Hz loop: step times (ms) and, busy, the workers' figures. Busy: the
    target selected (a training sample a frame) and a scoring job of 10 candidates a frame; with
    the gate on, the loop closes it for its step and opens it until the next tick, as
    runtime/pipeline.py does."""
    from edge_app.runtime.reid_workers import Job, PersonView, TargetReID
    from edge_app.types import Frame, Track

    frame_work, bgr, boxes, _ = work
    gated = LOOP_CONDITIONS[cond]
    rcfg = config_from_dict({"reid": {"target": {"min_train_steps": 10, "min_positives": 1}},
                             "runtime": {"idle_gate": bool(gated)}})
    reid = TargetReID(rcfg, embedder=None, models_dir=None)
    gate = reid.idle_gate
    tracks = [Track(id=i + 1, box=boxes[i], score=0.9, det_index=i) for i in range(4)]
    if gated is not None:
        reid.update(Frame(0, 0.0, bgr), tracks, frame_work()[1])
        reid.select(1)
    period = 1.0 / cfg.runtime.rate_hz
    ms, draw_ms, main_reid_ms, inside = [], [], [], []
    workers = [w.thread.native_id for w in (reid.trainer_worker, reid.scorer_worker) if w.thread is not None]
    me = threading.get_native_id()
    for k in range(frames):
        # the candidates' noise is drawn before the step (the live loop copies its maps, no draw)
        t_draw = time.perf_counter()
        noise = [rng.normal(0, 0.01, (1280, 8, 4)).astype(np.float32) for _ in range(10)]
        draw_ms.append((time.perf_counter() - t_draw) * 1000.0)
        if gate is not None:
            gate.close()
        w0, m0 = sum(_thread_sched(t)[0] for t in workers), _thread_sched(me)
        t0 = time.perf_counter()
        _, maps = frame_work()
        t_reid = time.perf_counter()
        reid.update(Frame(k + 1, (k + 1) * period, bgr), tracks, maps)
        if gated is not None:   # keep the scorer busy too: 10 candidates a frame
            views = tuple(PersonView(100 + j, boxes[j % 4].astype(np.float64), None, maps[j % 4] + noise[j])
                          for j in range(10))
            reid.score_jobs.put(Job(reid.machine.generation, k + 1, time.monotonic(), bgr.shape, views))
        dt = time.perf_counter() - t0
        w1, m1 = sum(_thread_sched(t)[0] for t in workers), _thread_sched(me)
        # the workers' CPU while the step ran, and the step's wait for a core
        inside.append(((w1 - w0) * 1000.0, (m1[1] - m0[1]) * 1000.0))
        ms.append(dt * 1000.0)
        main_reid_ms.append((time.perf_counter() - t_reid) * 1000.0)
        if gate is not None and dt < period:
            gate.open_for(period - dt)
        time.sleep(max(period - dt, 0.0))
    st = reid.stats()
    reid.close()
    runq = {"main_runnable_ms_mean": float(np.mean([x[1] for x in inside]))}
    return ms, (runq if gated is None else dict(runq, **_busy_figures(st, inside, main_reid_ms))), draw_ms


def _busy_figures(st: dict, inside: list, main_reid_ms: list) -> dict:
    """A busy block's worker figures from TargetReID.stats() and the per-step samples."""
    return {"worker_cpu_in_step_ms_mean": float(np.mean([x[0] for x in inside])),
            "main_thread_reid_ms_p50": pct(main_reid_ms, 50), "main_thread_reid_ms_p95": pct(main_reid_ms, 95),
            "train_steps": st["train_status"]["steps"], "reid_runs": st["reid_ms"]["n"],
            "train_steps_per_s": st["train_steps_per_s"], "model_ready": st["model_ready"],
            "reid_age_frames_max": st["reid_age_frames"].get("max"),
            "reid_age_frames_p50": st["reid_age_frames"].get("p50"),
            "reid_ready_ms_p50": st["reid_ready_ms"].get("p50"),
            "reid_ready_ms_p95": st["reid_ready_ms"].get("p95"),
            "train_ms_p95": st["train_ms"].get("p95"), "reid_ms_p95": st["reid_ms"].get("p95"),
            "idle_gate": st["idle_gate"]}


def main_loop_p95(cfg, models, emb, frames_per_block, blocks) -> dict:
    """Frame compute time of an emulated 5 Hz main loop: workers idle, busy without the idle
    gate, busy with it; blocks interleaved in one run."""
    work = loop_work(cfg, models, emb)
    rng = np.random.default_rng(0)
    ms = {c: [] for c in LOOP_CONDITIONS}
    stats = {c: [] for c in LOOP_CONDITIONS}
    draw = []
    load = [os.getloadavg()[0]]
    for _ in range(blocks):
        for cond in LOOP_CONDITIONS:
            m, st, d = _loop_block(cfg, work, cond, frames_per_block, rng)
            ms[cond] += m
            draw += d
            if st is not None:
                stats[cond].append(st)
            print(f"  {cond:<16} block p95 {pct(m, 95):.1f} ms", flush=True)
        load.append(os.getloadavg()[0])
    idle95 = pct(ms["idle"], 95)
    conds = {c: {"p50_ms": pct(v, 50), "p95_ms": pct(v, 95), "mean_ms": float(np.mean(v)),
                 "p95_over_idle": pct(v, 95) / idle95} for c, v in ms.items()}
    on, off = conds["busy, gate on"], conds["busy, gate off"]
    return {"loop": "detector + embedder" if work[3] else "embedder only", "rate_hz": cfg.runtime.rate_hz,
            "frames_each": len(ms["idle"]),
            "blocks": blocks, "conditions": conds, "idle_p50_ms": conds["idle"]["p50_ms"], "idle_p95_ms": idle95,
            "busy_p50_ms": on["p50_ms"], "busy_p95_ms": on["p95_ms"], "p95_ratio_busy_over_idle": on["p95_over_idle"],
            "busy_ungated_p95_ms": off["p95_ms"], "p95_ratio_ungated": off["p95_over_idle"],
            "goal_ratio": 1.10, "busy_worker_stats": stats, "noise_draw_ms_p50": pct(draw, 50),
            "load_1min": [min(load), max(load)]}


def _loop_md(m: dict) -> list:
    """The main-loop figure's lines of reid.md."""
    L = [f"- main loop ({m['loop']}, {m.get('rate_hz', 5.0):g} Hz, {m['frames_each']} frames each, "
         f"{m['blocks']} blocks interleaved, "
         f"load {m['load_1min'][0]:.1f}-{m['load_1min'][1]:.1f}): idle p95 {m['idle_p95_ms']:.1f} ms; both workers "
         f"busy with the idle gate (runtime.idle_gate, the default) p95 {m['busy_p95_ms']:.1f} ms, ratio "
         f"**{m['p95_ratio_busy_over_idle']:.3f}** (goal <= 1.10); without the gate p95 "
         f"{m['busy_ungated_p95_ms']:.1f} ms, ratio {m['p95_ratio_ungated']:.3f}", "",
         "| workers | p50 ms | p95 ms | mean ms | p95 / idle | workers' CPU inside the step ms | step waits for a "
         "core ms | training steps/s | re-ID result ready after submit p50 / p95 ms | result used frames after "
         "its frame (max) | units forced (train / score) |",
         "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for c, r in m["conditions"].items():
        w = m["busy_worker_stats"].get(c) or [{}]
        cpu = "-"
        if "worker_cpu_in_step_ms_mean" in w[0]:
            cpu = f"{np.mean([x['worker_cpu_in_step_ms_mean'] for x in w]):.1f}"
        runq = f"{np.mean([x.get('main_runnable_ms_mean', 0.0) for x in w]):.1f}"
        extra = "- | - | - | -"
        if "idle_gate" in w[0]:
            forced = (sum(x["idle_gate"]["train"].get("forced", 0) for x in w),
                      sum(x["idle_gate"]["score"].get("forced", 0) for x in w))
            extra = (f"{np.mean([x['train_steps_per_s'] for x in w]):.1f} | "
                     f"{np.mean([x['reid_ready_ms_p50'] or 0 for x in w]):.1f} / "
                     f"{max(x['reid_ready_ms_p95'] or 0 for x in w):.1f} | "
                     f"{max(x['reid_age_frames_max'] or 0 for x in w):.0f} | {forced[0]} / {forced[1]}")
        L.append(f"| {c} | {r['p50_ms']:.1f} | {r['p95_ms']:.1f} | {r['mean_ms']:.1f} | {r['p95_over_idle']:.3f} | "
                 f"{cpu} | {runq} | {extra} |")
    on = m["busy_worker_stats"].get("busy, gate on") or []
    if on:
        own = np.mean([x['main_thread_reid_ms_p50'] for x in on])
        L += ["", f"Busy, the loop's own re-ID work inside the step (TargetReID.update with the target "
              f"selected, and the 10-candidate job) takes p50 {own:.1f} ms "
              f"(p95 {max(x['main_thread_reid_ms_p95'] for x in on):.1f}): the gate cannot take that out of the step."]
    return L + ["", f"The candidates' noise of the busy blocks is drawn before each step (p50 "
                f"{m['noise_draw_ms_p50']:.1f} ms a frame; the live loop copies its maps and draws nothing).", ""]


def write_md(fig: dict, path: Path) -> None:
    L = ["# Target re-ID (OCBP) benchmark", "",
         f"Machine: {fig['machine']}. One run of `python bench/reid.py` on {fig.get('commit', '?')}; all figures "
         "from that run.", "",
         "## Ablation on the ccf protocol (4 positives + 8 negatives, delta_ReID 0.8)", "",
         "| budget | variant | seeds | accuracy | correct per seed | min pos score | max neg score | pos/neg stored |",
         "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in fig["ablation"]:
        L.append(f"| {r['budget']} | {r['variant']} | {r['seeds']} | {r['accuracy_mean']:.3f} | {r['correct']} | "
                 f"{r['min_positive_score']:.4f} | {r['max_negative_score']:.4f} | "
                 f"{r['positives_stored']}/{r['negatives_stored']} |")
    t, s, m = fig["train_step"], fig["scoring_10"], fig["main_loop"]
    L += ["", "## Speed (this CPU)", "",
          f"- training step (batch of 2): p50 {t['p50_ms']:.2f} ms, p95 {t['p95_ms']:.2f} ms (goal <= 10 ms; "
          "OCBP reports 273-692 ms on Jetson Orin GPUs)",
          f"- re-ID of 10 candidates incl. part features: numpy p50 {s['numpy']['total_p50_ms']:.2f} ms "
          f"(p95 {s['numpy']['total_p95_ms']:.2f}), onnxruntime p50 {s['onnxruntime']['total_p50_ms']:.2f} ms "
          f"(p95 {s['onnxruntime']['total_p95_ms']:.2f}); part features alone {s['numpy']['parts_p50_ms']:.2f} ms; "
          f"goal <= 30 ms (OCBP: 282-654 ms). Faster here: **{s['faster']}** "
          f"(onnxruntime/numpy = {s['ratio_onnxruntime_over_numpy']:.2f}).",
          ""] + _loop_md(m)
    path.write_text("\n".join(L) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default=str(ROOT / "models"))
    ap.add_argument("--quick", action="store_true", help="fewer seeds and frames")
    ap.add_argument("--loop-only", action="store_true", help="only the main-loop figure, printed (nothing written)")
    ap.add_argument("--frames", type=int, default=60, help="main loop: frames per block and condition "
                    "(300 per condition by default: the p95 of a few dozen frames is too coarse for a 10 %% goal)")
    ap.add_argument("--blocks", type=int, default=5, help="main loop: blocks of the three conditions")
    ap.add_argument("--loop-hz", type=float, default=None,
                    help="main loop: another rate than runtime.rate_hz (a check of the gate where a loaded "
                         "machine leaves no idle window at 5 Hz; not the goal's figure)")
    args = ap.parse_args(argv)
    cfg = load_config()
    if args.loop_hz:
        from dataclasses import replace

        cfg = replace(cfg, runtime=replace(cfg.runtime, rate_hz=args.loop_hz))
    models = Path(args.models)
    from export.run import ensure_reid_models

    ensure_reid_models(cfg, models)
    emb = Embedder(models, cfg.embedder, cfg.inference)
    seeds = {"default (300 steps)": [0] if args.quick else [0, 1, 2],
             "short (30 steps, 1 per sample)": [0, 1] if args.quick else [0, 1, 2, 3, 4]}
    fig = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"}
    import subprocess
    fig["commit"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                   text=True).stdout.strip() or "?"
    if args.loop_only:
        m = main_loop_p95(cfg, models, emb, args.frames, args.blocks)
        print(json.dumps(m, indent=2))
        print("\n".join(_loop_md(m)))
        print(f"p95 ratio: gate on {m['p95_ratio_busy_over_idle']:.3f}, gate off {m['p95_ratio_ungated']:.3f}")
        return 0
    print("ablation (ccf):", flush=True)
    fig["ablation"] = ablation(emb, cfg, seeds)
    fig["train_step"] = train_step_time(cfg, 100 if args.quick else 300)
    print("train step", fig["train_step"], flush=True)
    fig["scoring_10"] = scoring_time(cfg, models, 30 if args.quick else 100)
    print("scoring", fig["scoring_10"], flush=True)
    fig["main_loop"] = main_loop_p95(cfg, models, emb, 15 if args.quick else args.frames,
                                     2 if args.quick else args.blocks)
    print("main loop", fig["main_loop"], flush=True)
    fig["runtime_scorer"] = cfg.reid.workers.scorer
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "reid.json").write_text(json.dumps(fig, indent=2) + "\n")
    write_md(fig, out / "reid.md")
    print((out / "reid.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
