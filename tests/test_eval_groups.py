"""Group P/R/F1 criteria, group-box P/R, group CLEAR MOT and eval_groups on a real scene."""
import json
import os

import numpy as np
import pytest

from edge_app.config import Config
from edge_app.eval.groups import (GroupMOT, GroupScores, box_iou, count_box_matches,
                                  count_group_matches, eval_groups, format_groups_table, groups_match)

DATA = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "groups")


def test_member_overlap_criteria():
    assert groups_match([1, 2, 3], [1, 2], 2 / 3)          # 2 of 3 and 2 of 2
    assert not groups_match([1, 2, 3], [1, 2], 1.0)
    assert groups_match([1, 2], [2, 1], 1.0)
    assert not groups_match([1, 2, 3, 4], [1, 2], 2 / 3)    # 2 of 4 < 2/3
    assert not groups_match([1, 2], [1, 3], 2 / 3)          # 1 of 2 < 2/3
    assert groups_match([1, 2, 3, 4, 5, 6], [1, 2, 3, 4], 2 / 3)  # 4/6 and 4/4


def test_matches_are_one_to_one_and_pooled_over_frames():
    truth = [[1, 2, 3], [4, 5]]
    detected = [[1, 2], [1, 2, 3], [4, 5], [7, 8]]  # two candidates for the first true group
    assert count_group_matches(detected, truth, 2 / 3) == 2
    scores = GroupScores()
    scores.add(detected, truth)
    scores.add([[4, 5]], [[4, 5], [6, 9]])
    scores.add([], [])
    f = scores.figures()
    assert (f["detected_groups"], f["true_groups"], f["matched_23"], f["matched_1"]) == (5, 4, 3, 3)
    assert f["precision_23"] == pytest.approx(3 / 5) and f["recall_23"] == pytest.approx(3 / 4)
    assert f["f1_23"] == pytest.approx(2 * 0.6 * 0.75 / 1.35)
    assert f["frames"] == 3


def test_box_iou_and_threshold_matching():
    a = np.array([[0, 0, 10, 10], [20, 0, 30, 10]], float)
    b = np.array([[0, 0, 10, 5], [100, 100, 110, 110]], float)
    np.testing.assert_allclose(box_iou(a, b), [[0.5, 0.0], [0.0, 0.0]])
    assert count_box_matches(a, b, 0.5) == 1
    assert count_box_matches(a, b, 0.6) == 0
    scores = GroupScores()
    scores.add([[1, 2]], [[1, 2]], a[:1], b[:1])
    pr = scores.figures()["box_pr"]
    assert pr["0.5"]["precision"] == 1.0 and pr["0.6"]["precision"] == 0.0
    assert list(pr) == ["0.1", "0.2", "0.3", "0.4", "0.5", "0.6", "0.7", "0.8", "0.9"]


def test_group_mot_counts_switches_and_misses():
    mot = GroupMOT()
    boxes = np.array([[0, 0, 10, 10], [50, 0, 60, 10]], float)
    for _ in range(3):
        mot.add([1, 2], boxes, [7, 8], boxes)
    mot.add([1, 2], boxes, [8, 7], boxes)      # the two hypotheses swap
    mot.add([1, 2], boxes, [8], boxes[1:])     # 7 gone (one miss); 8 back on object 2 (a switch)
    f = mot.figures()
    assert (f["IDs"], f["FN"], f["FP"], f["GT"]) == (3, 1, 0, 2)
    assert f["MOTA"] == pytest.approx(1 - (1 + 0 + 3) / 10)
    assert f["MOTP_IoU_pct"] == pytest.approx(100.0) and "MOTP" not in f


def test_motp_is_the_papers_mean_iou_in_percent():
    """motmetrics' MOTP is the mean distance 1 - IoU (lower is better); the paper's (and
    the MOT devkit's) is the mean IoU of the matches in %, higher is better."""
    mot = GroupMOT()
    gt = np.array([[0, 0, 10, 10]], float)
    mot.add([1], gt, [5], np.array([[0, 0, 10, 8]], float))   # IoU 0.8
    mot.add([1], gt, [5], np.array([[0, 0, 10, 6]], float))   # IoU 0.6
    assert mot.figures()["MOTP_IoU_pct"] == pytest.approx(70.0)


@pytest.mark.shared_data("groups")
def test_eval_groups_on_eth_virtual_camera():
    f = eval_groups(os.path.join(DATA, "eth"), "regroup", "still", Config(), max_frames=250)
    for k in ("f1_23", "f1_1", "precision_23", "recall_23", "precision_1", "recall_1"):
        assert 0.0 <= f[k] <= 1.0
    assert f["true_groups"] > 20 and f["frames"] == 250
    assert f["f1_23"] >= f["f1_1"]  # T = 1 is the stricter criterion
    assert f["f1_23"] > 0.4         # far from chance on these frames
    assert set(f["mot"]) >= {"MOTA", "IDF1", "IDs", "MT", "ML"}
    assert json.loads(json.dumps(f))["f1_23"] == pytest.approx(f["f1_23"])   # what the CLI writes
    assert "T = 2/3" in format_groups_table(f)


@pytest.mark.shared_data("groups")
def test_eval_groups_world_positions_and_bad_arguments():
    f = eval_groups(os.path.join(DATA, "zara01"), "regroup-metric", "world", Config(), max_frames=200)
    assert f["f1_23"] > 0.5 and "mot" not in f
    with pytest.raises(ValueError, match="only regroup-metric"):
        eval_groups(os.path.join(DATA, "zara01"), "regroup", "world", Config())
    with pytest.raises(ValueError, match="method"):
        eval_groups(os.path.join(DATA, "zara01"), "dante", "still", Config())
    with pytest.raises(FileNotFoundError, match="no obsmat.txt"):
        eval_groups(os.path.join(DATA, "nowhere"), "regroup", "still", Config())
