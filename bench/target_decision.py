"""Offline look at the re-identification decision: every scored candidate of every identity's
replay (bench/target.py's perception cache, the chosen settings), with what the state machine
knew at that moment (the candidate track's birth, where the target was last seen, the other
candidates' scores), written to .cache/target-eval/decision-<config>-<seq>-<id>.json; then
candidate decision rules evaluated on those logs: the first frame each rule would re-identify,
and whether that is the right person.

    python bench/target_decision.py --capture --jobs 2     # replay, log (minutes)
    python bench/target_decision.py --write                # rules over the logs (seconds)

A first-firing look only: after a re-identification the live run goes on differently, so each
rule kept is confirmed on the full replay (bench/target.py).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
CACHE = ROOT / ".cache" / "target-eval"


def capture_one(args) -> tuple:
    seq, pid, overrides, name, controls_on = args
    import numpy as np

    import target as tb
    from edge_app.eval.target_seq import loop_frames, match_boxes, read_seqinfo, read_visible_gt
    from edge_app.reid import target as tsm
    from edge_app.runtime.target_eval import default_video, perceive_sequence
    from edge_app.runtime.target_eval import eval_target_seq

    seq_dir, video = tb.SEQS[seq]
    cfg = tb._cfg(overrides)
    info = read_seqinfo(seq_dir)
    gt = read_visible_gt(seq_dir)
    vpath = video or default_video(seq_dir)
    perceived = perceive_sequence(tb._cfg({}), vpath, loop_frames(info.length, info.fps, cfg.runtime.rate_hz))
    rows = []
    orig = tsm.TargetStateMachine.apply_scores

    def wrapped(self, generation, scores, tracks, descriptors=None, t=None):
        cur = tsm._visible(tracks)
        controls = {i: round(float(s), 4) for i, s in scores.items() if i in self._excluded}
        scores = {i: s for i, s in scores.items() if i not in controls}
        if (generation == self.generation and self.state == tsm.LOST and self.target_id not in cur
                and t is not None):
            k = int(round(t * info.fps))
            who = match_boxes({tr.id: np.asarray(tr.box, np.float64) for tr in tracks}, gt.get(k + 1, {}))
            ev = self.evidence
            cands = []
            for i, s in scores.items():
                if i not in cur:
                    continue
                first = self.linker.first.get(i)
                cands.append([i, who.get(i, 0), round(float(s), 4),
                              None if (m := ev.appearance_margin(cur[i], descriptors)) is None else round(m, 4),
                              bool(ev.plausible(cur[i], t)), None if first is None else round(first[0][0], 3),
                              None if first is None else bool(first[1]), bool(i in self._excluded)])
            vis_gt = sorted(set(who.values()))
            rows.append({"t": round(t, 3), "frame": k + 1, "last_seen_t": self.last_seen_t,
                         "left_view": bool(ev.left_view(getattr(self, "_shape", None), self.settings.target.exit_margin)),
                         "target_visible_gt": pid in vis_gt, "cands": cands,
                         "own": sorted(self._own),
                         "controls": [[i, who.get(i, 0), s] for i, s in controls.items() if i in cur]})
        return orig(self, generation, scores, tracks, descriptors, t)

    orig_step = tsm.TargetStateMachine.step

    def step(self, tracks, image_shape, *a, **kw):
        self._shape = image_shape
        plan = orig_step(self, tracks, image_shape, *a, **kw)
        if controls_on and plan.candidates:   # known others scored too (dropped before the decision)
            plan.candidates = plan.candidates + sorted(i for i in tsm._visible(tracks) if i in self._excluded)
        return plan

    tsm.TargetStateMachine.apply_scores = wrapped
    tsm.TargetStateMachine.step = step
    try:
        fig = eval_target_seq(str(seq_dir), cfg, None if video is None else str(video), ids=[pid],
                              perceived=perceived)
    finally:
        tsm.TargetStateMachine.apply_scores = orig
        tsm.TargetStateMachine.step = orig_step
    p = fig["per_identity"][0]
    ev = p.pop("evidence", [])
    (CACHE / f"evidence-{name}-{seq}-{pid}.json").write_text(json.dumps(ev, default=float))
    (CACHE / f"result-{name}-{seq}-{pid}.json").write_text(json.dumps([fig, p], default=float))
    doc = {"seq": seq, "id": pid, "fps": info.fps, "selected": p["selected_gt_frame"], "rows": rows,
           "reid_success": p["reid_success_rate"], "reids": p["reidentifications"]}
    (CACHE / f"decision-{name}-{seq}-{pid}.json").write_text(json.dumps(doc, default=float))
    return seq, pid, len(rows), p["reid_success_rate"], p["correct_reidentifications"], p["wrong_reidentifications"]


def load(name: str = "chosen") -> list:
    return [json.loads(p.read_text()) for p in sorted(CACHE.glob(f"decision-{name}-*.json"))]


def first_firing(doc: dict, rule) -> tuple | None:
    """(frame, gt person) of the first candidate ``rule`` accepts; ``rule(state, row, cand)``
    gets a per-identity dict it may keep state in."""
    state: dict = {}
    for row in doc["rows"]:
        acc = rule(state, row)
        if acc is not None:
            return row["frame"], acc
    return None


def evaluate(docs: list, rule, label: str) -> tuple:
    right = wrong = 0
    notes = []
    for d in docs:
        r = first_firing(d, rule)
        if r is None:
            continue
        ok = r[1] == d["id"]
        right += ok
        wrong += not ok
        notes.append(f"{d['seq'][:4]}{d['id']}@{r[0]}{'+' if ok else '-' + str(r[1])}")
    print(f"{label:60s} correct {right:2d} wrong {wrong:2d}  {' '.join(notes)}")
    return right, wrong, notes


def no_exit(rule):
    """``rule``, but nobody after the target was last seen at the image border."""
    def wrapped(st, row):
        acc = rule(st, row)   # the rule's own bookkeeping goes on
        return None if row["left_view"] else acc
    return wrapped


# ---------------------------------------------------------------- rules
def lo(s: float, eps: float = 1e-3) -> float:
    s = min(max(s, eps), 1 - eps)
    return math.log(s / (1 - s))


def sprt(thresh: float, floor: float = -50.0, need_plaus: bool = True, born_after: bool = False,
         margin_other: float | None = None, min_frames: int = 1):
    """Per track: the sum of the log-odds of its scores over its scored frames (never reset);
    accepted once above ``thresh``."""
    def rule(st, row):
        best = None
        sc = sorted((c[2] for c in row["cands"]), reverse=True)
        for c in row["cands"]:
            i, g, s, m, pl, birth, edge, exc = c
            acc = st.setdefault(i, [0.0, 0])
            acc[0] = max(acc[0] + lo(s), floor)
            acc[1] += 1
            if need_plaus and not pl:
                continue
            if margin_other is not None:
                others = [x[2] for x in row["cands"] if x[0] != i]
                if others and s - max(others) < margin_other:
                    continue
            if acc[0] >= thresh and acc[1] >= min_frames and (best is None or acc[0] > best[0]):
                best = (acc[0], g)
        return None if best is None else best[1]
    return rule


def streak(k: int, thr: float = 0.8, need_plaus: bool = True, margin_other: float | None = None,
           calib: float | None = None):
    def rule(st, row):
        keep = set()
        for c in row["cands"]:
            i, g, s, m, pl, *_ = c
            if s <= thr or (need_plaus and not pl):
                continue
            if calib is not None and (m is None or m < calib):
                continue
            if margin_other is not None:
                others = [x[2] for x in row["cands"] if x[0] != i]
                if others and s - max(others) < margin_other:
                    continue
            keep.add(i)
        prev = st.get("streak", {})
        st["streak"] = {i: prev.get(i, 0) + 1 for i in keep}
        ready = [(n, i) for i, n in st["streak"].items() if n >= k]
        if not ready:
            return None
        i = max(ready)[1]
        return next(c[1] for c in row["cands"] if c[0] == i)
    return rule


def consistent(k: int, q: float = 1.0, thr: float = 0.8, unique: bool = False, need_plaus: bool = True,
               calib: float | None = None, window: int | None = None):
    """Per track over all its scored frames (or the last ``window``): at least ``k`` scored,
    a share ``q`` of them above ``thr``, above it now; ``unique``: no other candidate above
    ``thr`` this frame."""
    def rule(st, row):
        best = None
        high = {c[0] for c in row["cands"] if c[2] > thr}
        for c in row["cands"]:
            i, g, s, m, pl, *_ = c
            h = st.setdefault(i, [])
            h.append(s > thr)
            w = h if window is None else h[-window:]
            if s <= thr or (need_plaus and not pl) or len(h) < k or sum(w) < q * len(w) - 1e-9:
                continue
            if unique and len(high) > 1:
                continue
            if calib is not None and (m is None or m < calib):
                continue
            if best is None or len(h) > best[0]:
                best = (len(h), g)
        return None if best is None else best[1]
    return rule


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--capture", action="store_true")
    ap.add_argument("--controls", action="store_true", help="with --capture: score the excluded people in view too")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--name", default="chosen")
    ap.add_argument("--write", action="store_true", help="write bench/results/target_decision.md")
    ap.add_argument("--seqs", nargs="+", default=["PETS09-S2L1", "TUD-Campus"])
    a = ap.parse_args()
    if a.capture:
        import target as tb
        jobs = [(s, pid, {}, a.name, a.controls) for s in a.seqs for pid in tb.eligible(s)]
        with ProcessPoolExecutor(a.jobs) as ex:
            for r in ex.map(capture_one, jobs):
                print(*r, flush=True)
        return 0
    docs = load(a.name)
    lines = [f"# Offline decision rules on the logged evidence (bench/target_decision.py, logs `{a.name}`)", "",
             "First model re-identification each rule would make per identity (PETS09-S2L1 and TUD-Campus, "
             f"{len(docs)} identities; TUD-Campus never scores a candidate): correct / wrong and where "
             "(`PETS<gt>@<frame>+` right, `-<gt picked>` wrong, 0 = nobody). `exit`: no model re-ID after the "
             "target was last seen at the image border. Set on PETS09-S2L1: in-sample. The logs in this file are "
             "the chosen replay on main cebd819, before these rules (the model then re-identified nobody, so each "
             "identity's whole absence is logged); after a first re-identification a live run goes on differently "
             "(bench/target.md has the full replays).", "",
             "| rule | correct | wrong | firings |", "|---|---|---|---|"]

    def row(rule, label):
        r, w, notes = evaluate(docs, rule, label)
        lines.append(f"| {label} | {r} | {w} | {' '.join(notes)} |")

    row(streak(3, calib=0.7), "previous chosen: 3 in a row > 0.8, plausible, calib 0.7")
    row(streak(1, need_plaus=False), "ocbp: 1 frame > 0.8")
    for k in (3, 6, 12):
        row(streak(k), f"{k} in a row > 0.8, plausible")
    for th in (10, 40):
        row(sprt(th), f"sum of log-odds of the track's scores >= {th}, plausible")
    for th in (10, 40):
        row(sprt(th, margin_other=0.9), f"log-odds >= {th}, score over every other candidate's by 0.9")
    for k in (6, 10, 20):
        for u in (False, True):
            row(consistent(k, 0.9, unique=u), f"track >= {k} scored, share 0.9 high{', unique above 0.8' if u else ''}")
    for k in (1, 3, 6):
        row(no_exit(streak(k)), f"exit + {k} in a row, plausible")
        row(no_exit(streak(k, calib=0.0)), f"exit + {k} in a row, plausible, calib 0")
    for k in (3, 6, 10, 15):
        for q in (1.0, 0.9, 0.8):
            row(no_exit(consistent(k, q)), f"exit + track >= {k} scored, share {q}")
    for m in (-0.3, 0.0, 0.2):
        row(no_exit(consistent(10, 0.9, calib=m)), f"exit + track >= 10, share 0.9, calib {m} (chosen: 0)")
    if a.write:
        (ROOT / "bench" / "results" / "target_decision.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
