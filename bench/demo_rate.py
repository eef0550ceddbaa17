"""Does `make demo` hold 5 Hz? Its exact run, over all 795 frames of vtest.avi, and the
variants it is compared with, one after another in the same invocation.

`make demo` runs ``edge-app run --config config/profiles/vtest-demo.yaml --source vtest.avi
--out out/demo --force --save-video``: 640 + band INT8 detector, appearance tracker with
MobileNetV2 descriptors per detection, target re-ID workers, every frame in order paced to
5 Hz, the annotated VP8 WebM. Each variant runs that same loop (``Pipeline.from_config`` with
``run``'s request) in its own process, with config overrides on top of the profile. Per variant:

- achieved Hz, deadline misses (all frames, first and second half: the crowd is in the second),
  per-stage wall p50/p95 (timing.json), frames.jsonl lines, the video's frames written/dropped;
- CPU time per thread (``/proc/self/task/*/stat``, sampled every second), grouped as the loop
  (main thread), each onnxruntime session's pool threads (found by the threads each session
  adds when it is created), the output writers and the re-ID workers; and the loop thread's
  own CPU per stage (``time.thread_time``). On a shared machine wall times are inflated by
  other processes; CPU per frame is what this process needs.
- the 1-minute load average before and after.

    python bench/demo_rate.py                          # the figure: every variant, 795 frames
    python bench/demo_rate.py --max-frames 60          # a quick end-to-end check
    python bench/demo_rate.py --variants demo demo-tuned

Writes bench/results/demo_rate.{json,md} (``--out`` elsewhere).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

RESULTS = ROOT / "bench" / "results"
PROFILE = ROOT / "config" / "profiles" / "vtest-demo.yaml"

# name -> (what it is, overrides on top of the demo profile, save the video)
VARIANTS = {
    "demo": ("make demo as it is: the profile (ONNX Runtime threads do not spin, the video encoder "
             "and re-ID workers run 10 nicer than the loop), VP8 video", {}, True),
    "demo-untuned": ("the profile with both tuning keys at the library defaults (spinning, one "
                     "priority): make demo before this change",
                     {"inference": {"allow_spinning": True}, "runtime": {"background_nice": 0}}, True),
    "demo-no-nice": ("spinning off, background threads at the loop's priority",
                     {"runtime": {"background_nice": 0}}, True),
    "demo-det1": ("the detector's sessions on 1 thread (the embedder keeps 2)",
                  {"detector": {"intra_op_threads": 1}}, True),
    "demo-video-half": ("the video at half size (384x288 VP8)", {"outputs": {"video_scale": 0.5}}, True),
    "demo-no-video": ("the profile without the annotated video", {}, False),
    "demo-no-gate": ("the profile with the re-ID workers free to run during the loop's step "
                     "(runtime.idle_gate false: the library before the idle gate)",
                     {"runtime": {"idle_gate": False}}, True),
}


# ---------------------------------------------------------------------------- in the child


def _tasks() -> dict:
    """tid -> CPU seconds (user + system) of every thread of this process."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for d in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{d}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            out[int(d)] = (int(fields[11]) + int(fields[12])) / tick
        except (OSError, IndexError, ValueError):
            continue   # the thread ended between listdir and open
    return out


class ThreadCpu:
    """Labels threads (onnxruntime pools by model file, Python threads by name) and keeps the
    last CPU total seen for each, sampled every ``every_s`` (a thread that ends loses at most
    that much)."""

    def __init__(self, every_s: float = 1.0):
        self.label: dict[int, str] = {threading.get_native_id(): "loop (main thread)"}
        self.cpu: dict[int, float] = {}
        self.every_s = every_s
        self._stop = threading.Event()
        self._patch_ort()

    def _patch_ort(self) -> None:
        import onnxruntime as ort

        orig = ort.InferenceSession.__init__
        me = self

        def init(sess, path_or_bytes, *a, **kw):
            before = set(_tasks())
            orig(sess, path_or_bytes, *a, **kw)
            name = Path(str(path_or_bytes)).name if isinstance(path_or_bytes, (str, Path)) else "bytes"
            for tid in set(_tasks()) - before:
                me.label.setdefault(tid, f"onnxruntime pool: {name}")

        ort.InferenceSession.__init__ = init

    def sample(self) -> None:
        for t in threading.enumerate():
            if t.native_id is not None and t.native_id not in self.label:
                self.label[t.native_id] = f"thread {t.name.split('-')[0] if t.name.startswith('Thread-') else t.name}"
        self.cpu.update(_tasks())

    def start(self) -> "ThreadCpu":
        def loop():
            while not self._stop.wait(self.every_s):
                self.sample()

        threading.Thread(target=loop, name="bench-sampler", daemon=True).start()
        return self

    def stop(self) -> dict:
        self._stop.set()
        self.sample()
        by: dict[str, float] = {}
        for tid, s in self.cpu.items():
            name = self.label.get(tid, "other native threads")
            by[name] = by.get(name, 0.0) + s
        return dict(sorted(by.items(), key=lambda kv: -kv[1]))


class CpuTimer:
    """Wraps the loop's Stopwatch: each stage's wall time as before, plus the loop thread's CPU."""

    def __init__(self, sw):
        self.sw = sw
        self.cpu_ms: dict[str, list] = {}

    def __call__(self, stage: str):
        timer = self

        class _Block:
            def __enter__(self):
                self.inner = timer.sw(stage)
                self.inner.__enter__()
                self.c0 = time.thread_time()

            def __exit__(self, *exc):
                timer.cpu_ms.setdefault(stage, []).append((time.thread_time() - self.c0) * 1000.0)
                return self.inner.__exit__(*exc)

        return _Block()


def _pct(values, q):
    import numpy as np

    return None if not len(values) else round(float(np.percentile(values, q)), 1)


def run_variant(name: str, max_frames, source: str) -> dict:
    import numpy as np

    from edge_app.config import load_config
    from edge_app.runtime.pipeline import Pipeline, RunRequest

    what, over, video = VARIANTS[name]
    load_before = os.getloadavg()
    tc = ThreadCpu()
    cfg = load_config(PROFILE, overrides=over)
    with tempfile.TemporaryDirectory(prefix="demo_rate_") as tmp:
        # edge-app run's request (runtime/entry.py run_pipeline), no control socket as in run
        endpoint = cfg.runtime.control_endpoint if cfg.runtime.control_in_run else ""
        req = RunRequest(source_uri=source, out_dir=tmp, max_frames=max_frames, save_video=video,
                         control_endpoint=endpoint, plots=False)
        pipe = Pipeline.from_config(cfg, req)
        cpu_timer = CpuTimer(pipe.sw)
        pipe.perception.timer = cpu_timer
        tc.start()
        c0, w0 = time.process_time(), time.monotonic()
        s = pipe.run()
        proc_cpu, wall = time.process_time() - c0, time.monotonic() - w0
        threads = tc.stop()
        lines = [json.loads(x) for x in open(Path(tmp) / "frames.jsonl")]
        video_files = [p.name for p in Path(tmp).glob("annotated.*")]
    it = np.asarray(pipe.timing.samples()["stage_ms"]["iteration"])
    budget = 1000.0 / cfg.runtime.rate_hz
    half = len(it) // 2
    people = np.asarray([len(r.get("persons", [])) for r in lines])
    frames = max(s["frames"], 1)
    return {
        "variant": name, "what": what, "overrides": over, "save_video": video,
        "load_avg_1m_before": round(load_before[0], 2), "load_avg_1m_after": round(os.getloadavg()[0], 2),
        "frames": s["frames"], "jsonl_lines": len(lines), "achieved_hz": s["achieved_hz"],
        "deadline_misses": s["deadline_misses"], "deadline_miss_rate": s["deadline_miss_rate"],
        "misses_first_half": int((it[:half] > budget).sum()), "misses_second_half": int((it[half:] > budget).sum()),
        "people_per_frame_mean_first_half": round(float(people[:half].mean()), 1) if half else None,
        "people_per_frame_mean_second_half": round(float(people[half:].mean()), 1) if half else None,
        "stages_wall_ms": {k: {"p50": v["p50"], "p95": v["p95"]} for k, v in s["stages"].items() if v.get("n")},
        "iteration_ms": {"p50": s["iteration"]["p50"], "p95": s["iteration"]["p95"]},
        "e2e_ms": {"p50": s["e2e_latency"]["p50"], "p95": s["e2e_latency"]["p95"]},
        "loop_thread_cpu_ms": {k: {"p50": _pct(v, 50), "p95": _pct(v, 95), "mean": round(float(np.mean(v)), 1)}
                               for k, v in cpu_timer.cpu_ms.items()},
        "process_cpu_ms_per_frame": round(1000.0 * proc_cpu / frames, 1),
        "process_cpu_cores": round(proc_cpu / max(wall, 1e-9), 2),
        "thread_cpu_ms_per_frame": {k: round(1000.0 * v / frames, 1) for k, v in threads.items()},
        "outputs": s.get("outputs"), "video_files": video_files,
        "train_steps_per_s": s.get("train_steps_per_s"),
    }


# ---------------------------------------------------------------------------- the parent


def render_md(doc: dict) -> str:
    rows = []
    for r in doc["runs"]:
        if "error" in r:
            rows.append(f"| {r['variant']} | failed: {r['error']} |" + " |" * 9)
            continue
        st = r["stages_wall_ms"]
        vid = (r.get("outputs") or {}).get("video") or {}
        v = (f"{vid.get('written', '-')}/{vid.get('dropped', '-')}/{vid.get('unwritten', 0 if vid.get('closed_cleanly') else vid.get('lag', '-'))}"
             if r["save_video"] else "off")
        rows.append(
            f"| {r['variant']} | {r['achieved_hz']:.3f} | {r['deadline_misses']} / {r['frames']} "
            f"({100 * r['deadline_miss_rate']:.1f} %) | {r['misses_first_half']} / {r['misses_second_half']} | "
            f"{st['detect']['p50']} / {st['detect']['p95']} | {st.get('embed', {}).get('p50')} / "
            f"{st.get('embed', {}).get('p95')} | {r['iteration_ms']['p50']} / {r['iteration_ms']['p95']} | "
            f"{r['process_cpu_ms_per_frame']} | {v} | {r['jsonl_lines']} | "
            f"{r['load_avg_1m_before']} -> {r['load_avg_1m_after']} |")
    cpu_rows = []
    for r in doc["runs"]:
        if "error" in r:
            continue
        top = ", ".join(f"{k} {v}" for k, v in list(r["thread_cpu_ms_per_frame"].items())[:8])
        loop = ", ".join(f"{k} {v['p50']}/{v['p95']}" for k, v in r["loop_thread_cpu_ms"].items())
        cpu_rows.append(f"| {r['variant']} | {top} | {loop} |")
    desc = "\n".join(f"- `{r['variant']}`: {r['what']}" + (f" (overrides {json.dumps(r['overrides'])})"
                                                            if r.get("overrides") else "")
                     for r in doc["runs"])
    return f"""# make demo's rate: {doc['frames_label']} of vtest.avi at 5 Hz, paced, every frame

`{doc['command']}` ({doc['host']}; started {doc['started_utc']}). Each variant is the loop of
`edge-app run --config config/profiles/vtest-demo.yaml --source vtest.avi --save-video` in its own
process, one after another. Wall times include whatever else ran on the machine (load average
before -> after in the last column); CPU per frame is this process's own need.

{desc}

| variant | Hz | deadline misses | misses 1st / 2nd half | detect p50 / p95 ms | embed p50 / p95 ms | frame work p50 / p95 ms | process CPU ms / frame | video written / dropped / unwritten at close | frames.jsonl lines | load 1 min |
| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |
{chr(10).join(rows)}

CPU time per frame by thread (ms) and the loop thread's own CPU per stage (p50 / p95 ms):

| variant | threads | loop thread per stage |
| --- | --- | --- |
{chr(10).join(cpu_rows)}
"""


def write(a, runs: list, started: str) -> None:
    from edge_app.runtime.host import host_info

    h = host_info()
    cmdline = "python bench/demo_rate.py" + "".join(f" {x}" for x in sys.argv[1:])
    doc = {"command": cmdline, "started_utc": started, "host": f"{h['cpu']} x{h['cpu_count']}",
           "frames_label": f"{a.max_frames} frames" if a.max_frames else "all frames", "runs": runs}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "demo_rate.json").write_text(json.dumps(doc, indent=1))
    (out / "demo_rate.md").write_text(render_md(doc))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--max-frames", type=int, default=None, help="default: every frame (795)")
    ap.add_argument("--source", default=None, help="video (default: vtest.avi from the data cache)")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.source is None:
        from edge_app.config import load_config
        from export.data import vtest_path

        a.source = str(vtest_path(load_config(PROFILE).export.cache_dir))
    if a.child:
        import logging

        logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(message)s")
        os.environ.setdefault("EDGE_APP_PROGRESS", "0")
        print("RESULT " + json.dumps(run_variant(a.child, a.max_frames, a.source)), flush=True)
        return 0
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    runs = []
    for name in a.variants:
        cmd = [sys.executable, __file__, "--child", name, "--source", a.source]
        if a.max_frames:
            cmd += ["--max-frames", str(a.max_frames)]
        print(f"[demo_rate] {name} ...", flush=True)
        p = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
        res = next((json.loads(x[7:]) for x in p.stdout.splitlines() if x.startswith("RESULT ")), None)
        if res is None:
            err = (p.stderr.strip().splitlines() or ["no output"])[-1]
            print(p.stderr[-3000:], file=sys.stderr)
            res = {"variant": name, "error": err[:200]}
        else:
            print(f"[demo_rate] {name}: {res['achieved_hz']:.3f} Hz, {res['deadline_misses']} / {res['frames']} "
                  f"misses, {res['process_cpu_ms_per_frame']} ms CPU / frame", flush=True)
        runs.append(res)
        write(a, runs, started)   # after each variant: a cut-short invocation keeps what it measured
    print(render_md(json.loads((Path(a.out) / "demo_rate.json").read_text())))
    return 0 if all("error" not in r for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
