"""ccf one-class protocol on the real crops, and the success-rate metric."""
import json
from pathlib import Path

import numpy as np
import pytest

from edge_app.config import config_from_dict, load_config
from edge_app.eval.target import (ccf_part_features, ccf_protocol, eval_ccf, format_target_table,
                                  load_ccf, success_rate)
from export.reid_cnn import ensure_reid_models

ROOT = Path(__file__).resolve().parents[1]
CCF = ROOT.parent / "shared" / "data" / "reid" / "ccf"


@pytest.fixture(scope="module")
def setup():
    if not CCF.is_dir():
        pytest.fail(f"{CCF} is missing: the shared data folder must sit beside the repo")
    cfg = load_config()
    return cfg, ensure_reid_models(cfg, ROOT / "models")


def test_ccf_all_twelve_correct_at_0_8(setup, tmp_path):
    cfg, models = setup
    out = tmp_path / "ccf.json"
    fig = eval_ccf(str(CCF), cfg, models, json_path=str(out))
    assert fig["total"] == 12 and fig["positives"] == 4 and fig["negatives"] == 8
    # measured: p11-p14 score 0.9999, every distractor 0.0002 (seed 0, 300 steps)
    assert fig["correct"] == 12, format_target_table(fig)
    assert fig["min_positive_score"] > 0.8 > fig["max_negative_score"]
    assert set(fig["scores"]) == {"p11", "p12", "p13", "p14"} | {f"n{m}-0{k}" for m in range(11, 15) for k in (1, 2)}
    assert json.loads(out.read_text())["correct"] == 12
    assert "12/12 correct" in format_target_table(fig)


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
