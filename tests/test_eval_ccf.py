"""ccf one-class protocol on the real crops, and the success-rate metric."""
import json
from pathlib import Path

import numpy as np
import pytest

from edge_app.config import config_from_dict, load_config
from edge_app.eval.target import (ccf_part_features, ccf_protocol, eval_ccf, format_target_table,
                                  load_ccf, success_rate)
from export.run import ensure_reid_models

ROOT = Path(__file__).resolve().parents[1]
CCF = ROOT.parent / "shared" / "data" / "reid" / "ccf"


@pytest.fixture(scope="module")
def setup():
    if not CCF.is_dir():
        pytest.skip(f"{CCF} is missing")   # the shared_data marker names what and from where
    cfg = load_config()
    return cfg, ensure_reid_models(cfg, ROOT / "models")


@pytest.mark.shared_data("reid/ccf")
def test_ccf_all_twelve_correct_at_0_8(setup):
    cfg, models = setup
    fig = eval_ccf(str(CCF), cfg, models)
    assert fig["total"] == 12 and fig["positives"] == 4 and fig["negatives"] == 8
    # measured: p11-p14 score 0.9999, every distractor 0.0002 (seed 0, 300 steps)
    assert fig["correct"] == 12, format_target_table(fig)
    assert fig["min_positive_score"] > 0.8 > fig["max_negative_score"]
    assert set(fig["scores"]) == {"p11", "p12", "p13", "p14"} | {f"n{m}-0{k}" for m in range(11, 15) for k in (1, 2)}
    assert json.loads(json.dumps(fig))["correct"] == 12                # what the CLI writes
    assert "12/12 correct" in format_target_table(fig)


@pytest.mark.shared_data("reid/ccf")
def test_ccf_without_any_negative_or_training_fails(setup):
    """The protocol can fail: an untrained model cannot separate the target."""
    cfg, models = setup
    from edge_app.inference.embedder import Embedder

    emb = Embedder(models, cfg.embedder, cfg.inference)
    feats = ccf_part_features(load_ccf(CCF), emb, cfg.reid.parts)
    weak = config_from_dict({"reid": {"ccf_train_steps": 1, "workers": {"train_steps_per_sample": 1},
                                      "memory": {"pseudo_negatives": False}}})
    only_pos = {k: v for k, v in feats.items() if v[1] or v[0] > 10}
    fig = ccf_protocol(only_pos, weak.reid)
    assert fig["train_steps"] == 0 and fig["correct"] < 12


def test_bad_ccf_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="ccf folder"):
        load_ccf(tmp_path / "nope")
    (tmp_path / "p01.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(ValueError, match="p01.jpg: not a readable image"):
        load_ccf(tmp_path)


def test_success_rate():
    truth = [[0, 0, 100, 200], None, [10, 10, 110, 210], [0, 0, 100, 200], [np.nan] * 4]
    pred = [[30, 0, 130, 200], [0, 0, 1, 1], None, [60, 0, 160, 200], None]
    # frame 0: 30 px off (hit); 1, 4 not annotated; 2 missing (miss); 3: 60 px off (miss)
    assert success_rate(pred, truth, px=50) == pytest.approx(1 / 3)
    assert success_rate(pred, truth, px=60) == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="no annotated frame"):
        success_rate([None], [None])
    with pytest.raises(ValueError, match="2 predictions for 1 frames"):
        success_rate([None, None], [[0, 0, 1, 1]])


# ---------------------------------------------------------------- a finished run on a sequence

def _sequence(folder: Path, truth: dict, run: dict, run_dir: str = "run-a") -> Path:
    """gt/target.txt (``truth``: 1-based frame -> x1 y1 x2 y2 or None) and frames.jsonl
    (``run``: 0-based frame -> (target id, {person id: box}))."""
    (folder / "gt").mkdir(parents=True, exist_ok=True)
    rows = [f"{f}," if b is None else f"{f},{b[0]},{b[1]},{b[2] - b[0]},{b[3] - b[1]}" for f, b in sorted(truth.items())]
    (folder / "gt" / "target.txt").write_text("\n".join(rows) + "\n")
    out = folder / run_dir
    out.mkdir(exist_ok=True)
    with open(out / "frames.jsonl", "w") as fh:
        for k, (tid, persons) in sorted(run.items()):
            fh.write(json.dumps({"schema": 1, "frame": k, "t": 0.2 * k,
                                 "persons": [{"id": i, "box": b} for i, b in persons.items()],
                                 "target": {"id": tid, "state": "tracking" if tid else "lost"}}) + "\n")
    return out


def test_eval_target_sequence_scores_a_run(tmp_path):
    from edge_app.eval.target import eval_target_sequence

    cfg = load_config()
    t = [100, 100, 160, 300]
    far = [400, 100, 460, 300]
    truth = {1: t, 2: t, 3: None, 4: t, 5: t, 6: t, 7: t}
    run = {0: (1, {1: t}), 1: (1, {1: t, 2: far}), 2: (None, {2: far}),
           3: (2, {2: far, 3: t}),            # the wrong person: a failure
           4: (None, {3: t}),                 # lost: a failure
           5: (3, {3: [110, 100, 170, 300]})}  # 10 px off: a success; frame 7 is missing: a failure
    run_dir = _sequence(tmp_path, truth, run)
    fig = eval_target_sequence(str(tmp_path), cfg, None)
    assert (fig["correct"], fig["total"], fig["frames"]) == (3, 6, 7)
    assert fig["target_success_rate"] == pytest.approx(3 / 6)
    # visible frames 1 2 4 5 6 7: hit hit miss miss hit miss -> 2 losses, 1 recovery
    assert fig["losses"] == 2 and fig["recoveries"] == 1 and fig["frames_missing"] == 1
    assert fig["frames_jsonl"] == str(run_dir / "frames.jsonl")
    # the run folder itself gives the same figures; the table names the counts
    assert eval_target_sequence(str(run_dir), cfg, None)["correct"] == 3
    assert "3/6" in format_target_table(fig)
    # the success radius is the config's
    wide = config_from_dict({"eval": {"target_success_px": 400.0}})
    assert eval_target_sequence(str(tmp_path), wide, None)["correct"] == 4


def test_eval_target_sequence_errors_name_the_problem(tmp_path):
    from edge_app.eval.target import eval_target_sequence

    cfg = load_config()
    with pytest.raises(FileNotFoundError, match=r"gt/target\.txt"):
        eval_target_sequence(str(tmp_path), cfg, None)
    (tmp_path / "gt").mkdir()
    (tmp_path / "gt" / "target.txt").write_text("1,0,0,10,20\n")
    with pytest.raises(FileNotFoundError, match="no frames.jsonl"):
        eval_target_sequence(str(tmp_path), cfg, None)
    box = [0, 0, 10, 20]
    _sequence(tmp_path, {1: box}, {0: (1, {1: box})}, "run-a")
    _sequence(tmp_path, {1: box}, {0: (1, {1: box})}, "run-b")
    with pytest.raises(ValueError, match="2 runs"):
        eval_target_sequence(str(tmp_path), cfg, None)
    (tmp_path / "run-b" / "frames.jsonl").write_text('{"frame": 0, "persons": [{"id": 1, "box": [1, 2]}], '
                                                    '"target": {"id": 1}}\n')
    with pytest.raises(ValueError, match="frame 0: person 1 box"):
        eval_target_sequence(str(tmp_path / "run-b"), cfg, None)
    _sequence(tmp_path, {1: None}, {0: (None, {})}, "run-a")
    with pytest.raises(ValueError, match="visible in no frame"):
        eval_target_sequence(str(tmp_path / "run-a"), cfg, None)


def test_cli_eval_target_sequence_writes_json(tmp_path, capsys):
    from edge_app.cli import main

    box = [0, 0, 10, 20]
    _sequence(tmp_path, {1: box, 2: box}, {0: (1, {1: box}), 1: (None, {})})
    assert main(["eval", "target", "--sequence", str(tmp_path), "--json", str(tmp_path / "t.json")]) == 0
    assert "1/2" in capsys.readouterr().out
    assert json.loads((tmp_path / "t.json").read_text())["target_success_rate"] == pytest.approx(0.5)
