"""Target re-ID on real video: the per-identity protocol (`edge-app eval target --seq`) on
PETS09-S2L1 (vtest.avi, 7 fps) and TUD-Campus (25 fps), the ablation of the decision's
levers, and one timeline PNG per identity.

    python bench/target.py                       # chosen settings + ablation + timelines
    python bench/target.py --only chosen         # one configuration
    python bench/target.py --jobs 2
    python bench/target.py --table --jobs 2      # the ablation (TABLE) as one table from one run

`--table` runs TABLE's rows afresh (nothing merged from earlier runs) and writes the
commit, whether the tree was dirty (refused unless --allow-dirty), the load average and
the seconds per row into target.json's "_run" and target.md; every row carries its run.

Perception (detector at the profile's 960, descriptors, feature maps) is computed once
per sequence into .cache/target-eval/ and replayed per identity (edge_app.runtime.
target_replay). Settings were chosen on PETS09-S2L1; TUD-Campus is the check.
Writes bench/results/target.json, target.md and target-timelines/<seq>-id<N>.png; the
per-identity results (with their frame-by-frame timelines) and the evidence of every
scored candidate stay in .cache/target-eval/ (`--report` rebuilds the tables from them).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data" / "mot15"
VTEST = Path.home() / ".cache" / "edge_app" / "data" / "vtest.avi"
SEQS = {"PETS09-S2L1": (DATA / "PETS09-S2L1", VTEST), "TUD-Campus": (DATA / "TUD-Campus", None)}
PROFILE = ROOT / "config" / "profiles" / "vtest-demo.yaml"
RESULTS = ROOT / "bench" / "results"

OFF = {"plausibility": False, "calibration": False, "handover_s": 0.0, "link_s": 0.0, "confirm_frames": 1,
       "lost_after_s": 0.0, "track_min_frames": 1, "track_high_share": 0.0, "model_after_exit": True,
       "clear_candidate": False, "own_jump_ratio": 0.0}
# (name, what it changes, reid overrides); "chosen" is the default config (config/default.yaml)
CONFIGS = [
    ("chosen", "the defaults (all levers as chosen)", {}),
    ("ocbp", "OCBP's decision only: one score > delta_reid, no evidence checks", {"target": OFF}),
    ("no-handover", "chosen, no gate handover (the tracklet link stays)", {"target": {"handover_s": 0.0}}),
    ("no-link", "chosen, no tracklet link (the gate handover stays)", {"target": {"link_s": 0.0}}),
    ("no-motion", "chosen, neither gate handover nor tracklet link", {"target": {"handover_s": 0.0, "link_s": 0.0}}),
    ("no-calibration", "chosen, calibration off (model re-ID on score + plausibility; no appearance guard on "
     "handovers)", {"target": {"calibration": False}}),
    ("no-track-evidence", "chosen, model re-ID on 3 scored frames in a row (confirm_frames) without the track-level "
     "evidence (track_min_frames 1)", {"target": {"track_min_frames": 1, "track_high_share": 0.0}}),
    ("model-after-exit", "chosen, model re-ID also after the target was last seen at the image border",
     {"target": {"model_after_exit": True}}),
    ("margin-0.7", "chosen, model re-ID at a calibration margin of 0.7 (not 0)", {"target": {"calib_margin": 0.7}}),
    ("margin-0.3", "chosen, model re-ID at a calibration margin of 0.3 (not 0)", {"target": {"calib_margin": 0.3}}),
    ("no-plausibility", "chosen, plausibility off", {"target": {"plausibility": False}}),
    ("no-centring", "chosen, calibration on raw descriptors", {"target": {"centred": False}}),
    ("confirm-1", "chosen, one frame confirmation of model re-ID", {"target": {"confirm_frames": 1}}),
    ("no-grace", "chosen, lost at the first missed detection", {"target": {"lost_after_s": 0.0}}),
    ("grace-0.4", "chosen, lost after 0.4 s of missed detections (not 1.0)", {"target": {"lost_after_s": 0.4}}),
    ("no-overrule", "chosen, a new track's appearance never overrules the tracker (a birth while the tracker kept "
     "the target's track) nor a hidden competitor", {"target": {"appearance_overrule": False}}),
    ("handover-frames-1", "chosen, a handover on one frame (not 2)", {"target": {"handover_frames": 1}}),
    ("handover-3s", "chosen, handover window 3 s (not 5)", {"target": {"handover_s": 3.0}}),
    ("no-clearance", "chosen, any excluded track in the gate blocks a handover (the earlier rule)",
     {"target": {"handover_clearance_m": 100.0, "handover_close_margin": 2.0}}),
    ("no-close-margin", "chosen, an excluded track within 1 m blocks whatever the appearance",
     {"target": {"handover_close_margin": 2.0}}),
    ("no-exit-rule", "chosen, handovers also after the target was last seen at the image border",
     {"target": {"exit_margin": 0.0}}),
    ("no-gate-cap", "chosen, the gate grows without the 2.5 m cap", {"target": {"handover_max_gate_m": 100.0}}),
    ("loose-gate", "chosen, gate capped at 2.5 m (not 1.5) and the appearance guard at -0.1 (not 0)",
     {"target": {"handover_max_gate_m": 2.5, "handover_margin": -0.1}}),
    ("gate-1.5", "chosen, gate growing at 1.5 m/s (not 1)", {"target": {"handover_speed_error_mps": 1.5}}),
    ("no-pseudo", "chosen, pseudo-negatives off", {"memory": {"pseudo_negatives": False}}),
    ("delta-sim-0.5", "chosen, memory delta_sim 0.5", {"memory": {"delta_sim": 0.5}}),
    ("delta-sim-0.3", "chosen, memory delta_sim 0.3", {"memory": {"delta_sim": 0.3}}),
    ("ocbp-no-pseudo", "ocbp, pseudo-negatives off", {"target": OFF, "memory": {"pseudo_negatives": False}}),
    ("ocbp-delta-sim-0.5", "ocbp, memory delta_sim 0.5", {"target": OFF, "memory": {"delta_sim": 0.5}}),
    ("ocbp-delta-sim-0.3", "ocbp, memory delta_sim 0.3", {"target": OFF, "memory": {"delta_sim": 0.3}}),
    ("ocbp-delta-sim-0.9", "ocbp, memory delta_sim 0.9", {"target": OFF, "memory": {"delta_sim": 0.9}}),
    # issue 15 lane 15f: re-acquisition speed (reid/decision.py)
    ("no-clear-candidate", "chosen, every model re-ID waits for the full track-level evidence (no 'nobody competes' "
     "short cut)", {"target": {"clear_candidate": False}}),
    ("frame-calibration", "chosen, the calibration margin asked in every frame of the streak (not the track's mean)",
     {"target": {"track_calibration": False}}),
    ("streak-after-evidence", "chosen, the confirm_frames streak starts once the track-level evidence holds",
     {"target": {"confirm_during_evidence": False}}),
    ("no-motion-in-grace", "chosen, no gate handover / tracklet link during the 1 s grace",
     {"target": {"motion_in_grace": False}}),
    ("no-own-jump", "chosen, the target's own track matched again after a coast is trusted (own_jump_ratio 0: lane "
     "15g's check off)", {"target": {"own_jump_ratio": 0.0}}),
    # issue 15 lane 15i: the tracker's birth rule where the missing target could be (reid/birth_hint.py)
    ("no-birth-hint", "chosen, the tracker's birth rule (birth_quantile) everywhere, also where the missing target "
     "could be (tracks shared across identities)", {"target": {"birth_hint": False}}),
    # issue 15 lane 15k: generalisation guards (reid/evidence.py, decision.py, own_track.py)
    ("exit-all-edges", "chosen, the exit rule counts the image's top and bottom for every box (exit_tall_fraction 1: "
     "the rule before lane 15k)", {"target": {"exit_tall_fraction": 1.0}}),
    ("no-clear-gate", "chosen, the clear_candidate short cut for a track born anywhere inside the image (not only "
     "in the lost target's gate)", {"target": {"clear_gate": False}}),
    ("no-suspect-candidate", "chosen, a suspect own track is no model candidate (only the gate takes it back)",
     {"target": {"own_suspect_candidate": False}}),
    ("no-occluder", "chosen, a new track much larger than the target's last box may be handed the target "
     "(occluder_ratio 0)", {"target": {"occluder_ratio": 0.0}}),
    ("before-15k", "chosen with the 15k guards off (exit rule on every edge, no clear gate, no suspect candidate, no "
     "occluder check)",
     {"target": {"exit_tall_fraction": 1.0, "clear_gate": False, "own_suspect_candidate": False,
                 "occluder_ratio": 0.0}}),
    ("decision-before-15f", "chosen with the four 15f levers off (the decision as on main 6b5ec89)",
     {"target": {"clear_candidate": False, "track_calibration": False, "confirm_during_evidence": False,
                 "motion_in_grace": False}}),
]
# the ablation as one table (issue 15 item 5): OCBP's memory on/off for chosen and ocbp, delta_sim <= 0.5 and
# the default 0.75, then each lever of chosen off
TABLE = ["chosen", "ocbp", "no-pseudo", "ocbp-no-pseudo", "delta-sim-0.5", "ocbp-delta-sim-0.5", "delta-sim-0.3",
         "ocbp-delta-sim-0.3", "model-after-exit", "no-track-evidence", "no-calibration", "no-overrule", "no-handover",
         "no-link", "no-exit-rule", "no-plausibility", "no-centring", "confirm-1", "no-grace", "no-clear-candidate",
         "frame-calibration", "streak-after-evidence", "no-motion-in-grace", "no-own-jump", "no-birth-hint",
         "exit-all-edges", "no-clear-gate", "no-suspect-candidate", "no-occluder"]
KEYS = ("mean_success_rate", "mean_reid_success_rate", "wrong_reidentifications", "correct_reidentifications",
        "false_target_frames", "median_reacquire_s", "min_reid_success_rate_100", "returns",
        "returns_never_reacquired")


def _cfg(overrides):
    from edge_app.config import load_config

    overrides = dict(overrides or {})
    tracking = overrides.pop("_tracking", None)   # the one tracker setting the bench varies
    doc = ({"reid": overrides} if overrides else {}) | ({"tracking": tracking} if tracking else {})
    return load_config(str(PROFILE), doc or None)


def eligible(seq: str) -> list:
    from edge_app.eval.target_seq import identities, read_visible_gt

    return identities(read_visible_gt(SEQS[seq][0]), [], 50)


DELTA_REID = 0.8   # reid.target.delta_reid (OCBP's), asserted against the config in main()
_SHARED: dict = {}   # seq -> (perception, tracks), set before the pool forks (the workers inherit it)


def prepare(seq: str) -> None:
    """Perception (cached on disk) and the tracker's tracks of ``seq`` without a target, once for
    every identity and configuration whose tracks do not depend on the target (no birth hint:
    target_replay.tracks_depend_on_target); the others run their tracker per identity."""
    from edge_app.eval.target_seq import loop_frames, read_seqinfo
    from edge_app.runtime.target_eval import default_video, perceive_sequence
    from edge_app.runtime.target_replay import track_sequence

    info = read_seqinfo(SEQS[seq][0])
    cfg = _cfg({})
    video = SEQS[seq][1] or default_video(SEQS[seq][0])
    perceived = perceive_sequence(cfg, video, loop_frames(info.length, info.fps, cfg.runtime.rate_hz),
                                  ROOT / ".cache" / "target-eval")
    _SHARED[seq] = (perceived, track_sequence(perceived, info.fps, cfg, video))


def run_one(args) -> tuple:
    """One identity of one configuration (the pool runs identities side by side)."""
    name, seq, pid, overrides = args
    from edge_app.runtime.target_eval import eval_target_seq
    from edge_app.runtime.target_replay import tracks_depend_on_target

    seq_dir, video = SEQS[seq]
    t0 = time.perf_counter()
    cfg = _cfg(overrides)
    if cfg.tracking != _cfg({}).tracking:
        raise ValueError(f"{name}: changes the tracker; the shared tracks would not be its own")
    perceived, tracked = _SHARED.get(seq, (None, None))
    if tracks_depend_on_target(cfg):
        tracked = None   # the tracker takes this identity's birth hint: its own tracker run
    fig = eval_target_seq(str(seq_dir), cfg, None if video is None else str(video), ids=[pid],
                          perceived=perceived, tracked=tracked, cache_dir=ROOT / ".cache" / "target-eval")
    p = fig["per_identity"][0]
    p["wall_s"] = round(time.perf_counter() - t0, 1)
    return name, seq, fig, p


def model_counts(p: dict, evidence: list, delta_reid: float) -> None:
    """The model's own figures, before any decision: of the scored candidates (the target
    lost), how many were the person's own tracks and how many of those scored above
    delta_reid; the same for everyone else (other people and boxes matching nobody)."""
    own = [e[2] for e in evidence if e[1] == p["id"]]
    other = [e[2] for e in evidence if e[1] != p["id"]]
    p["model_scored"] = {"own": len(own), "own_high": sum(v > delta_reid for v in own),
                         "others": len(other), "others_high": sum(v > delta_reid for v in other)}


def merge(figs: list) -> dict:
    from edge_app.eval.target_seq import summarise

    per_id = sorted((f[1] for f in figs), key=lambda p: p["id"])
    head = {k: v for k, v in figs[0][0].items() if k not in ("per_identity",) and k not in summarise([])}
    counts = [p["model_scored"] for p in per_id if "model_scored" in p]
    total = {k: sum(c[k] for c in counts) for k in ("own", "own_high", "others", "others_high")} if counts else None
    return {**head, **summarise(per_id), "model_scored": total, "per_identity": per_id}


def timeline_png(seq: str, p: dict, path: Path, evidence: list | None = None, fps: float | None = None) -> None:
    """The timeline of one identity; ``evidence`` (the scored candidates: t, gt person, score,
    margin, plausible) fills the score panel: the model's score of every candidate while the
    target is lost, the person's own tracks in green, everyone else in grey."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = p["timeline"]
    f = np.array([r[0] for r in rows])
    fig, ax = plt.subplots(4, 1, figsize=(12, 5.5), sharex=True,
                           gridspec_kw={"height_ratios": [1, 1, 1.4, 1.6]})
    ax[0].fill_between(f, 0, [r[1] for r in rows], step="mid", color="0.6", label="visible (gt)")
    ax[0].fill_between(f, 0, [0.6 * r[2] for r in rows], step="mid", color="tab:blue", label="detected")
    ax[0].set_yticks([]); ax[0].legend(loc="upper right", fontsize=7, ncol=2)
    colours = {"tracking": "tab:green", "reidentified": "tab:olive", "lost": "tab:red", "none": "0.85"}
    for st, c in colours.items():
        m = np.array([r[3] == st for r in rows])
        ax[1].fill_between(f, 0, m.astype(float), step="mid", color=c, label=st)
    ax[1].set_yticks([]); ax[1].legend(loc="upper right", fontsize=7, ncol=4)
    sc = np.array([np.nan if r[4] is None else r[4] for r in rows], float)
    if evidence and fps:
        ev = np.array([(e[0] * fps + 1, e[1], e[2]) for e in evidence], float)
        own = ev[:, 1] == p["id"]
        ax[2].plot(ev[~own, 0], ev[~own, 2], ".", ms=2, color="0.6", label="others scored")
        ax[2].plot(ev[own, 0], ev[own, 2], ".", ms=3, color="tab:green", label=f"gt {p['id']} scored")
    ax[2].plot(f, sc, ".", ms=3, color="k", label="target's score")
    ax[2].set_ylim(-0.05, 1.05); ax[2].set_ylabel("score", fontsize=8)
    ax[2].legend(loc="upper right", fontsize=7, ncol=3)
    who = np.array([np.nan if r[5] is None else r[5] for r in rows], float)
    hit = np.array([r[6] for r in rows], bool)
    ax[3].plot(f[hit], who[hit], "|", color="tab:green", ms=6, label=f"gt {p['id']} (hit)")
    ax[3].plot(f[~hit], who[~hit], "|", color="tab:red", ms=6, label="other / nobody (0)")
    ax[3].set_ylabel("reported gt id", fontsize=8); ax[3].legend(loc="upper right", fontsize=7, ncol=2)
    for r in p["reidentifications"]:
        for a in ax:
            a.axvline(r["frame"], color="tab:green" if r["correct"] else "tab:red", lw=0.8, alpha=0.7)
    ax[3].set_xlabel("gt frame")
    sr = "-" if p["success_rate"] is None else f"{p['success_rate']:.3f}"
    rr = "-" if p["reid_success_rate"] is None else f"{p['reid_success_rate']:.3f}"
    fig.suptitle(f"{seq} gt {p['id']}: success {sr}, reid_success {rr}, re-IDs {p['correct_reidentifications']} "
                 f"correct / {p['wrong_reidentifications']} wrong (vertical lines)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _losses(r: dict) -> str:
    """Missed detected frames by cause (eval.target_seq.loss_cause), in LOSS_CAUSES order."""
    from edge_app.eval.target_seq import LOSS_CAUSES

    return " / ".join(str(r.get("losses", {}).get(k, "-")) for k in LOSS_CAUSES)


def _shares(r: dict) -> str:
    m = r.get("model_scored")
    if not m:
        return "-"
    share = lambda a, b: "-" if not b else f"{a / b:.2f} of {b}"  # noqa: E731
    return f"{share(m['own_high'], m['own'])} / {share(m['others_high'], m['others'])}"


def table(results: dict) -> str:
    lines = ["| config | main | sequence | mean success | mean reid_success | wrong re-IDs | correct re-IDs | false-target "
             "frames | median re-acq. (s) | min reid_success (>=100 frames) | missed frames: wrong track / coasting "
             "/ no track / excluded / lost | model: own tracks / others above delta_reid |", "|" + "---|" * 12]
    f = lambda v: "-" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))  # noqa: E731
    for name in sorted(results, key=lambda n: TABLE.index(n) if n in TABLE else len(TABLE)):
        for seq in SEQS:
            r = results.get(name, {}).get(seq)
            if r is None:
                continue
            lines.append(f"| {name} | {r.get('run', {}).get('commit', '?')} | {seq} | {f(r['mean_success_rate'])} | {f(r['mean_reid_success_rate'])} | "
                         f"{r['wrong_reidentifications']} | {r['correct_reidentifications']} | "
                         f"{r['false_target_frames']} | {f(r['median_reacquire_s'])} | "
                         f"{f(r['min_reid_success_rate_100'])} | {_losses(r)} | {_shares(r)} |")
    return "\n".join(lines)


def identity_table(results: dict, name: str = "chosen") -> str:
    """One row per identity of one configuration (the goal: none with >= 100 frames below 0.90)."""
    lines = ["| sequence | gt id | visible | detected | success | reid_success | re-IDs correct / wrong | "
             "returns (re-acquired after s) | missed: wrong / coast / no track / excl. / lost |", "|" + "---|" * 9]
    f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
    for seq, r in results.get(name, {}).items():
        for p in r["per_identity"]:
            ret = ", ".join("never" if x["reacquired_s"] is None else f"{x['reacquired_s']:.1f}" for x in p["returns"])
            lines.append(f"| {seq} | {p['id']} | {p['visible_frames']} | {p['detected_frames']} | "
                         f"{f(p['success_rate'])} | {f(p['reid_success_rate'])} | {p['correct_reidentifications']} / "
                         f"{p['wrong_reidentifications']} | {ret or '-'} | {_losses(p)} |")
    return "\n".join(lines)


def write_md(out: Path, results: dict, run: dict | None = None) -> None:
    what = "\n".join(f"- `{n}`: {w}" for n, w, _ in CONFIGS if n in results)
    notes = RESULTS / "target-notes.md"
    head = "" if run is None else run_line(run) + "\n\n"
    (out / "target.md").write_text("# Target re-ID on real video (bench/target.py)\n\n" + head + what + "\n\n"
                                   + table(results) + "\n\n## Per identity (`chosen`)\n\n" + identity_table(results)
                                   + "\n" + ("\n" + notes.read_text() if notes.is_file() else ""))


def report(out: Path, timelines: bool = False) -> int:
    """target.json / target.md again from the per-identity results in the cache: the rows of
    the run recorded in target.json's "_run" (with its commit and load), else every
    configuration whose identities are all there; with ``timelines``, chosen's timelines
    redrawn. The figures are the cached runs'; only the rendering is this code's."""
    cache = ROOT / ".cache" / "target-eval"
    old = json.loads((out / "target.json").read_text()) if (out / "target.json").is_file() else {}
    run = old.get("_run")
    names = list(run["row_s"]) if run else [c[0] for c in CONFIGS]
    results: dict = {}
    for name in names:
        for seq in SEQS:
            files = [cache / f"result-{name}-{seq}-{pid}.json" for pid in eligible(seq)]
            if not all(f.is_file() for f in files):
                continue
            figs = [tuple(json.loads(f.read_text())) for f in files]
            for _, q in figs:
                ev = cache / f"evidence-{name}-{seq}-{q['id']}.json"
                ev = json.loads(ev.read_text()) if ev.is_file() else None
                if ev is not None:
                    model_counts(q, ev, DELTA_REID)
                if name == "chosen" and timelines:   # redrawn from the cached runs
                    timeline_png(seq, q, out / "target-timelines" / f"{seq}-id{q['id']:02d}.png", ev,
                                 figs[0][0].get("fps"))
                q.pop("timeline", None)
            fig = merge(figs)
            if old.get(name, {}).get(seq, {}).get("run"):
                fig["run"] = old[name][seq]["run"]
            results.setdefault(name, {})[seq] = fig
    (out / "target.json").write_text(json.dumps({"_run": run, **results} if run else results, indent=1) + "\n")
    write_md(out, results, run)
    print(table(results))
    return 0


def git_state() -> dict:
    """The checkout's commit, its subject, and whether tracked files differ from it."""
    import subprocess

    git = lambda *a: subprocess.run(["git", "-C", str(ROOT), *a], capture_output=True, text=True,  # noqa: E731
                                    check=True).stdout.strip()
    return {"commit": git("rev-parse", "--short", "HEAD"), "subject": git("log", "-1", "--format=%s")[:100],
            "dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}


def run_line(run: dict) -> str:
    rows = ", ".join(f"{n} {s}" for n, s in run.get("row_s", {}).items())
    return (f"Run: commit {run['commit']}{' (DIRTY tree)' if run['dirty'] else ''} \"{run['subject']}\", "
            f"{run['started']} - {run.get('finished', '?')} UTC, --jobs {run['jobs']}, load average (1 min) "
            f"{run['load'][0]:.1f} - {run['load'][1]:.1f}; seconds per row (sum of its identities' wall time, "
            f"not a timing): {rows}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="+", help="configuration names (merged into target.json)")
    ap.add_argument("--table", action="store_true", help="TABLE's rows afresh, one run, nothing merged")
    ap.add_argument("--allow-dirty", action="store_true", help="run on a tree that differs from its commit (warns)")
    ap.add_argument("--jobs", type=int, default=4)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--seqs", nargs="+", default=list(SEQS), choices=list(SEQS))
    ap.add_argument("--report", action="store_true",
                    help="only write target.json / target.md from the per-identity results in .cache/target-eval/")
    ap.add_argument("--timelines", action="store_true", help="with --report: redraw chosen's timelines from the cache")
    a = ap.parse_args()
    if a.report:
        return report(Path(a.out), a.timelines)
    import multiprocessing as mp
    import os

    run = git_state()
    if run["dirty"]:
        if not a.allow_dirty:
            sys.exit(f"{ROOT}: tracked files differ from {run['commit']}; commit, or --allow-dirty")
        print(f"warning: dirty tree at {run['commit']}: the figures are not that commit's", file=sys.stderr)
    if _cfg({}).reid.target.delta_reid != DELTA_REID:
        sys.exit(f"reid.target.delta_reid is not {DELTA_REID}: set DELTA_REID")
    loads = [os.getloadavg()[0]]
    run.update(started=time.strftime("%Y-%m-%d %H:%M", time.gmtime()), jobs=a.jobs)
    names = a.only or (TABLE if a.table else [c[0] for c in CONFIGS])
    overrides = {c[0]: c[2] for c in CONFIGS}
    for seq in a.seqs:   # perception and tracks once per sequence, before the pool forks
        prepare(seq)
    jobs = sorted(((n, s, pid, overrides[n]) for n in names for s in a.seqs for pid in eligible(s)),
                  key=lambda j: (names.index(j[0]), j[1] != "PETS09-S2L1", j[2]))   # long identities first
    out = Path(a.out)
    path = out / "target.json"
    results = {} if a.table or not path.is_file() else json.loads(path.read_text())
    results.pop("_run", None)
    done: dict = {}
    evidence: dict = {}
    cache = ROOT / ".cache" / "target-eval"
    row_s: dict = {}
    with ProcessPoolExecutor(a.jobs, mp_context=mp.get_context("fork")) as ex:
        for fut in as_completed([ex.submit(run_one, j) for j in jobs]):
            name, seq, fig, p = fut.result()
            loads.append(os.getloadavg()[0])
            row_s[name] = round(row_s.get(name, 0.0) + p["wall_s"])
            ev = p.pop("evidence", [])
            model_counts(p, ev, DELTA_REID)
            evidence[(name, seq, p["id"])] = ev
            (cache / f"evidence-{name}-{seq}-{p['id']}.json").write_text(json.dumps(ev, default=float))
            (cache / f"result-{name}-{seq}-{p['id']}.json").write_text(json.dumps([fig, p], default=float))
            done.setdefault((name, seq), []).append((fig, p))
            if len(done[(name, seq)]) < len(eligible(seq)):
                continue
            fig = merge(done[(name, seq)])
            fig["run"] = {"commit": run["commit"], "dirty": run["dirty"], "started": run["started"]}
            print(f"{time.strftime('%H:%M:%S')} {name} {seq} ({row_s[name]} s, load {loads[-1]:.1f}): "
                  + ", ".join(f"{k} {fig[k]}" for k in KEYS), flush=True)
            if name == "chosen":
                for q in fig["per_identity"]:
                    timeline_png(seq, q, out / "target-timelines" / f"{seq}-id{q['id']:02d}.png",
                                 evidence.get((name, seq, q["id"])), fig.get("fps"))
            for q in fig["per_identity"]:
                q.pop("timeline", None)
            results.setdefault(name, {})[seq] = fig
            run.update(finished=time.strftime("%Y-%m-%d %H:%M", time.gmtime()), load=[min(loads), max(loads)],
                       row_s=row_s)
            path.write_text(json.dumps({"_run": run, **results} if a.table else results, indent=1) + "\n")
            write_md(out, results, run if a.table else None)
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
