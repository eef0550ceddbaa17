"""Two runs of the runtime soak bench side by side: is a timing figure within run-to-run noise?

    .venv/bin/python bench/timing_pair.py --seconds 120            # run bench/runtime.py twice
    .venv/bin/python bench/timing_pair.py --compare A.json B.json  # two finished runtime.json

Each run is ``bench/runtime.py --seconds S --out DIR`` in its own process, one after the other
(on a quiet machine: the figures are wall-clock). Prints each figure of both runs, their
difference in %, and the load average before each run; writes nothing else.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ("achieved_hz", "deadline_miss_rate", "dropped_frames", "e2e_p50_ms", "e2e_p95_ms",
           "train_steps_per_s", "rss_growth_from_60s_pct")
STAGES = ("capture", "detect", "embed", "track", "groups", "target", "output")


def rows(a: dict, b: dict) -> list:
    out = [(k, a.get(k), b.get(k)) for k in FIGURES]
    for st in STAGES:
        for q in ("p50", "p95"):
            out.append((f"{st} {q} ms", (a.get("stages", {}).get(st) or {}).get(q),
                        (b.get("stages", {}).get(st) or {}).get(q)))
    return out


def table(a: dict, b: dict, loads=("?", "?")) -> str:
    lines = [f"{'figure':<24} {'run 1':>10} {'run 2':>10} {'diff %':>8}",
             f"{'load before':<24} {loads[0]:>10} {loads[1]:>10}"]
    for name, x, y in rows(a, b):
        if x is None or y is None:
            continue
        d = "" if not x else f"{100.0 * (y - x) / abs(x):+.1f}"
        lines.append(f"{name:<24} {x:>10.3f} {y:>10.3f} {d:>8}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--compare", nargs=2, metavar="JSON")
    a = ap.parse_args(argv)
    if a.compare:
        print(table(*(json.loads(Path(p).read_text()) for p in a.compare)))
        return 0
    runs, loads = [], []
    with tempfile.TemporaryDirectory(prefix="timing_pair_") as tmp:
        for i in (1, 2):
            out = Path(tmp) / f"run{i}"
            loads.append(f"{os.getloadavg()[0]:.2f}")
            subprocess.run([sys.executable, str(ROOT / "bench" / "runtime.py"), "--seconds", str(a.seconds),
                            "--out", str(out)], check=True, cwd=ROOT)
            runs.append(json.loads((out / "runtime.json").read_text()))
    print(table(runs[0], runs[1], loads))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
