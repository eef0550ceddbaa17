"""The whole pipeline scored on a video with MOT ground truth (short slices of TUD-Campus.mp4
and vtest.avi = PETS09-S2L1): frame alignment, the sequence's clock, the raw-detection
figures, determinism, the CLI."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from edge_app.eval.mot_video import SequenceClockSource, eval_mot_video, records_to_table
from edge_app.runtime.collect import run_collecting
from edge_app.runtime.pipeline import build_stages
from edge_app.sources import open_source
from edge_app.tracking.mot_io import read_gt
from edge_app.types import Detections

N = 20   # frames of each slice


class GtEchoDetector:
    """Answers video frame k with the ground-truth boxes of gt frame k + 1 (score 0.9)."""

    info = None

    def __init__(self, gt):
        self.gt = gt

    def detect(self, bgr, index):
        rows = self.gt.rows_of(index + 1)
        tlwh = self.gt.tlwh[rows]
        boxes = np.concatenate([tlwh[:, :2], tlwh[:, :2] + tlwh[:, 2:]], axis=1).astype(np.float32)
        return Detections(boxes, np.full(len(rows), 0.9, np.float32), None, None, None, index)


def _sort_cfg(cfg):
    return dataclasses.replace(cfg, tracking=dataclasses.replace(cfg.tracking, tracker="sort"))


def test_video_frame_k_is_gt_frame_k_plus_1_through_the_real_loop(cfg, models_dir, vtest, shared_data):
    """A detector that echoes gt frame k + 1 for video frame k scores perfectly: the alignment,
    the raw-detection recorder and the track table line up (and the clock is the sequence's)."""
    seq = shared_data / "mot15" / "PETS09-S2L1"
    gt = read_gt(str(seq / "gt" / "gt.txt"))
    seen_t = []

    def runner(run_cfg, source, wrap):
        stages = build_stages(run_cfg)
        stages.detector = GtEchoDetector(gt)
        records, summary = run_collecting(run_cfg, source, wrap, stages=stages)
        seen_t.extend(r["t"] for r in records)
        return records, summary

    fig = eval_mot_video([str(seq)], [str(vtest)], _sort_cfg(cfg), runner, max_frames=N)
    d = fig["detection"]["OVERALL"]
    n_gt = int((gt.frames <= N).sum())
    assert (d["Rcll"], d["Prcn"], d["AP"], d["GT"], d["TP"]) == (1.0, 1.0, pytest.approx(1.0), n_gt, n_gt)
    o = fig["OVERALL"]
    assert o["FP"] == 0 and o["IDs"] == 0 and o["MOTA"] > 0.9     # SORT holds back unconfirmed boxes only
    assert seen_t == pytest.approx([k / 7.0 for k in range(N)], abs=1e-4)   # seqinfo.ini: 7 fps, not 10
    t = fig["timing"]["PETS09-S2L1"]
    assert (t["frames"], t["frames_missing"], t["sequence_fps"], t["gt_frames"]) == (N, 0, 7.0, N)


def test_real_detector_on_tud_campus_is_scored_and_repeatable(cfg, models_dir, shared_data):
    seq = shared_data / "mot15" / "TUD-Campus"
    video = str(seq / "TUD-Campus.mp4")
    a = eval_mot_video([str(seq)], [video], cfg, run_collecting, tracker="sort", max_frames=N)
    b = eval_mot_video([str(seq)], [video], cfg, run_collecting, tracker="sort", max_frames=N)
    for k in ("MOTA", "IDF1", "HOTA", "IDs", "FP", "FN"):
        assert a["OVERALL"][k] == b["OVERALL"][k], k            # deterministic: every frame, in order
    assert a["detection"] == b["detection"]
    d = a["detection"]["OVERALL"]
    # YOLO11n-pose at 640 finds most of TUD's people (measured: Rcll 0.82, Prcn 0.85 on 25 frames)
    assert d["Rcll"] > 0.7 and d["Prcn"] > 0.75 and 0.6 < d["AP"] <= 1.0
    assert d["GT"] == int((read_gt(str(seq / "gt" / "gt.txt")).frames <= N).sum())
    assert a["OVERALL"]["HOTA"] > 0.35 and a["tracker"] == "sort"
    t = a["timing"]["TUD-Campus"]
    assert t["frames"] == N and t["detect_ms"]["p50"] > 0 and t["budget_ms"] == pytest.approx(200.0)
    assert t["deadline_miss_rate"] == pytest.approx(t["deadline_misses"] / N)
    assert t["holds_rate"] == (t["deadline_misses"] / N < 0.01)


def test_sequence_clock_source_keeps_file_positions(vtest):
    src = SequenceClockSource(open_source(str(vtest)), 7.0, max_frames=3)
    frames = list(src)
    assert [f.index for f in frames] == [0, 1, 2]
    assert [f.t for f in frames] == pytest.approx([0.0, 1 / 7, 2 / 7])
    assert src.fps == 7.0 and src.skipped == 0


def test_records_to_table_shifts_frames_and_keeps_tracks_only():
    recs = [{"frame": 0, "persons": [{"id": 3, "box": [10, 20, 50, 120], "score": 0.8},
                                     {"id": None, "box": [0, 0, 1, 1], "score": 0.1}]},
            {"frame": 1, "persons": []}]
    t = records_to_table(recs)
    assert t.frames.tolist() == [1] and t.ids.tolist() == [3]
    np.testing.assert_allclose(t.tlwh[0], [10, 20, 40, 100])


def test_one_video_per_sequence():
    with pytest.raises(ValueError, match="2 sequences but 1 videos"):
        eval_mot_video(["a", "b"], ["v"], None, None)


def test_cli_eval_mot_on_a_video_slice_writes_json(tmp_path, models_dir, shared_data, capsys):
    from edge_app.cli import main

    out = tmp_path / "m.json"
    rc = main(["eval", "mot", "--seq", str(shared_data / "mot15" / "TUD-Campus"), "--tracker", "bytetrack",
               "--max-frames", "8", "--json", str(out)])
    assert rc == 0
    fig = json.loads(out.read_text())
    assert fig["tracker"] == "bytetrack" and fig["timing"]["TUD-Campus"]["frames"] == 8
    assert set(fig["detection"]) == {"per_sequence", "OVERALL"} and "HOTA" in fig["OVERALL"]
    assert "raw detections" in capsys.readouterr().out
    # a sequence without a video beside one with a video: a one-line error
    rc = main(["eval", "mot", "--seq", str(shared_data / "mot15" / "TUD-Campus"),
               str(shared_data / "mot15" / "TUD-Stadtmitte")])
    assert rc == 2 and "TUD-Stadtmitte has no video" in capsys.readouterr().err


def test_video_fps_setting_retimes_a_file(vtest):
    from edge_app.sources.settings import SourceSettings
    from edge_app.sources.video import VideoSource

    src = VideoSource(str(vtest), SourceSettings(video_fps=7.0))
    ts = [src.read().t for _ in range(3)]
    src.close()
    assert src.fps == 7.0 and ts == pytest.approx([0.0, 1 / 7, 2 / 7])


def test_score_run_scores_a_finished_runs_records(shared_data, tmp_path, capsys):
    """A run whose records are gt frames 1..10 exactly (video frame k = gt frame k+1): perfect
    on those frames; the rest of the sequence's gt frames are missing and count as misses."""
    from edge_app.cli import main
    from edge_app.eval.mot_video import score_run

    seq = shared_data / "mot15" / "TUD-Campus"
    gt = read_gt(str(seq / "gt" / "gt.txt"))
    records = {}
    for k in range(10):
        rows = gt.rows_of(k + 1)
        records[k] = {"frame": k, "persons": [{"id": int(gt.ids[r]), "score": 1.0,
                                               "box": [gt.tlwh[r, 0], gt.tlwh[r, 1], gt.tlwh[r, 0] + gt.tlwh[r, 2],
                                                       gt.tlwh[r, 1] + gt.tlwh[r, 3]]} for r in rows]}
    fig = score_run([str(seq)], [records])
    n10, n = int((gt.frames <= 10).sum()), len(gt)
    o = fig["OVERALL"]
    assert (o["FP"], o["IDs"], o["FN"]) == (0, 0, n - n10)
    assert fig["timing"]["TUD-Campus"]["frames_missing"] == gt.last_frame - 10
    path = tmp_path / "frames.jsonl"
    path.write_text("".join(json.dumps(records[k]) + "\n" for k in sorted(records)))
    assert main(["eval", "mot", "--seq", str(seq), "--frames-jsonl", str(path)]) == 0
    assert f"10 of {gt.last_frame} gt frames in the run" in capsys.readouterr().out
    path.write_text("not json\n")
    assert main(["eval", "mot", "--seq", str(seq), "--frames-jsonl", str(path)]) == 2
    assert "frames.jsonl:1: not a frames.jsonl record" in capsys.readouterr().err


def test_frames_jsonl_with_runs_appended_reads_the_last_run(tmp_path, caplog):
    """`edge-app run --force` appends to frames.jsonl: a rerun of 3 frames after a run of 5 must
    be read as those 3 frames alone, not with the first run's frames 3 and 4."""
    from edge_app.eval.io import read_frames_jsonl

    path = tmp_path / "frames.jsonl"
    first = [{"frame": k, "persons": [{"id": 1}]} for k in range(5)]
    second = [{"frame": k, "persons": [{"id": 2}]} for k in range(3)]
    path.write_text("".join(json.dumps(r) + "\n" for r in first + second))
    with caplog.at_level("WARNING"):
        recs = read_frames_jsonl(str(path))
    assert sorted(recs) == [0, 1, 2]
    assert all(r["persons"][0]["id"] == 2 for r in recs.values())
    assert "holds 2 runs" in caplog.text and "from line 6" in caplog.text
    path.write_text("".join(json.dumps(r) + "\n" for r in first))   # one run: every frame, no warning
    caplog.clear()
    assert sorted(read_frames_jsonl(str(path))) == list(range(5)) and "runs" not in caplog.text
