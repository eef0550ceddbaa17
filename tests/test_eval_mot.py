"""MOT15 readers/writers and scoring against published figures on the shared TUD files."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from edge_app.eval.mot import eval_mot, format_mot_table, load_sequences, score_sequences
from edge_app.tracking.mot_io import (MotFormatError, MotTable, detections_per_frame, read_mot,
                                      write_mot)
from edge_app.tracking.settings import TrackingSettings

MOT15 = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mot15"
SEQS = [str(MOT15 / "TUD-Campus"), str(MOT15 / "TUD-Stadtmitte")]
needs_data = pytest.mark.shared_data("mot15")


@needs_data
def test_reference_result_reproduces_motmetrics_and_trackeval(tmp_path):
    fig = eval_mot(SEQS, "file", TrackingSettings())
    o = fig["OVERALL"]
    # motmetrics' own test_motchallenge_files, OVERALL
    expected = {"IDF1": 0.624296, "IDP": 0.799176, "IDR": 0.512211, "Rcll": 0.602640, "Prcn": 0.940268,
                "MOTA": 0.555116, "MOTP_IoU_pct": 100 * (1 - 0.330177)}  # motmetrics' motp is 1 - IoU
    for k, v in expected.items():
        assert o[k] == pytest.approx(v, abs=1e-4 if k == "MOTP_IoU_pct" else 1e-6), k
    assert {k: o[k] for k in ("GT", "MT", "PT", "ML", "FP", "FN", "IDs", "FM")} == \
        {"GT": 18, "MT": 6, "PT": 10, "ML": 2, "FP": 58, "FN": 602, "IDs": 14, "FM": 13}
    assert round(o["HOTA"], 3) == 0.400  # mmtracking's TrackEval assertion
    on_disk = json.loads(json.dumps(fig))      # what the CLI writes (the library writes nothing)
    assert set(on_disk["per_sequence"]) == {"TUD-Campus", "TUD-Stadtmitte"}
    assert isinstance(on_disk["OVERALL"]["IDs"], int) and isinstance(on_disk["OVERALL"]["MOTA"], float)
    for key in ("MOTA", "MOTP_IoU_pct", "IDF1", "IDs", "FP", "FN", "MT", "ML", "Rcll", "Prcn", "HOTA"):
        assert key in on_disk["per_sequence"]["TUD-Campus"]
    assert "OVERALL" in format_mot_table(fig) and "TUD-Campus" in format_mot_table(fig)


@needs_data
def test_scoring_a_written_result_file_gives_the_same_figures(tmp_path):
    seqs = load_sequences(SEQS[:1], "bytetrack", TrackingSettings())
    write_mot(str(tmp_path / "TUD-Campus.txt"), seqs[0].result)
    direct = score_sequences(seqs)
    again = eval_mot(SEQS[:1], "file", TrackingSettings(),
                     result_files={"TUD-Campus": str(tmp_path / "TUD-Campus.txt")})
    for k in ("MOTA", "IDF1", "HOTA", "IDs", "FP", "FN"):
        assert again["OVERALL"][k] == pytest.approx(direct["OVERALL"][k], abs=1e-3), k


def test_perfect_and_empty_results_score_as_expected(tmp_path):
    seq = tmp_path / "SEQ"
    (seq / "gt").mkdir(parents=True)
    (seq / "det").mkdir()
    rows = [f"{f},{i},{10 + 5 * f + 100 * i},50,40,100,1,-1,-1,-1" for f in range(1, 11) for i in (1, 2)]
    (seq / "gt" / "gt.txt").write_text("\n".join(rows) + "\n")
    (seq / "perfect.txt").write_text("\n".join(rows) + "\n")
    (seq / "empty.txt").write_text("")
    p = eval_mot([str(seq)], "file", result_files={"SEQ": str(seq / "perfect.txt")})["OVERALL"]
    assert (p["MOTA"], p["IDF1"], p["IDs"], p["FP"], p["FN"], p["MT"]) == (1.0, 1.0, 0, 0, 0, 2)
    assert p["HOTA"] == pytest.approx(1.0)
    e = eval_mot([str(seq)], "file", result_files={"SEQ": str(seq / "empty.txt")})["OVERALL"]
    assert (e["FN"], e["FP"], e["ML"], e["HOTA"]) == (20, 0, 2, 0.0)


def test_mot_io_round_trip_and_frames(tmp_path):
    t = MotTable(np.array([2, 1, 1]), np.array([7, 3, 4]), np.array([[1, 2, 3, 4], [5, 6, 7, 8], [0, 0, 1, 1.5]]),
                 np.array([0.5, 0.25, 1.0]))
    p = tmp_path / "r.txt"
    write_mot(str(p), t)
    back = read_mot(str(p))
    assert back.frames.tolist() == [1, 1, 2] and back.ids.tolist() == [3, 4, 7]
    np.testing.assert_allclose(back.tlwh[2], [1, 2, 3, 4])
    per = detections_per_frame(back, n_frames=3)
    assert [len(d) for d in per] == [2, 1, 0] and [d.frame_index for d in per] == [1, 2, 3]
    np.testing.assert_allclose(per[1].boxes[0], [1, 2, 4, 6])  # x1 y1 x2 y2


@pytest.mark.parametrize("line,msg", [("1,2,3", "at least 7 columns"), ("1,-1,a,2,3,4,1", "not a number"),
                                      ("0,-1,1,2,3,4,1", "frame must be"), ("1,-1,nan,2,3,4,1", "NaN")])
def test_mot_reader_names_file_and_line(tmp_path, line, msg):
    p = tmp_path / "det.txt"
    p.write_text("1,-1,1,2,3,4,0.9\n" + line + "\n")
    with pytest.raises(MotFormatError, match=rf"det.txt:2: .*{msg}"):
        read_mot(str(p))


def _walker_sequence(root: Path, gap=range(20, 30), n=50) -> str:
    """One person walking right, undetected for 10 frames (0.4 s at 25 fps)."""
    rows = [(f, 1, 100.0 + 4 * f, 100.0, 60.0, 180.0) for f in range(1, n + 1)]
    for sub, keep in (("gt", lambda f: True), ("det", lambda f: f not in gap)):
        (root / sub).mkdir(parents=True, exist_ok=True)
        with open(root / sub / f"{sub}.txt", "w") as fh:
            for f, i, x, y, w, h in rows:
                if keep(f):
                    fh.write(f"{f},{i if sub == 'gt' else -1},{x},{y},{w},{h},1,-1,-1,-1\n")
    return str(root)


def test_frame_rate_gives_seconds_based_trackers_their_clock(tmp_path):
    """depth_sort keeps a track 1 s (max_age_s): at 25 fps a 10-frame gap is bridged; without
    a clock it assumes 5 Hz (5 frames) and the person comes back under a new id."""
    seq = _walker_sequence(tmp_path / "WALK")
    no_clock = eval_mot([seq], "depth_sort", TrackingSettings())
    assert no_clock["OVERALL"]["IDs"] == 1
    at_25 = eval_mot([seq], "depth_sort", TrackingSettings(), fps=25)
    assert at_25["OVERALL"]["IDs"] == 0
    # seqinfo.ini (MOT Challenge layout) gives the rate by itself
    (tmp_path / "WALK" / "seqinfo.ini").write_text("[Sequence]\nname=WALK\nframeRate=25\n")
    assert eval_mot([seq], "depth_sort", TrackingSettings())["OVERALL"]["IDs"] == 0


def test_bad_frame_rate_names_its_source(tmp_path):
    from edge_app.eval.mot import sequence_frame_rate

    with pytest.raises(ValueError, match="fps must be positive"):
        sequence_frame_rate(str(tmp_path), fps=0)
    (tmp_path / "seqinfo.ini").write_text("[Sequence]\nframeRate=fast\n")
    with pytest.raises(ValueError, match=r"seqinfo.ini: \[Sequence\] frameRate"):
        sequence_frame_rate(str(tmp_path))
    (tmp_path / "seqinfo.ini").write_text("[Sequence]\nframeRate=-5\n")
    with pytest.raises(ValueError, match="must be positive"):
        sequence_frame_rate(str(tmp_path))


@needs_data
def test_pooled_hota_of_subsets_matches_trackeval_overall():
    from edge_app.eval.mot import hota_results, load_sequences, pooled_hota, score_sequences

    seqs = load_sequences(SEQS, "file", TrackingSettings())
    fig = score_sequences(seqs)
    res = hota_results(seqs)
    assert pooled_hota(res, ["TUD-Campus", "TUD-Stadtmitte"]) == pytest.approx(fig["OVERALL"]["HOTA"], abs=1e-12)
    assert pooled_hota(res, ["TUD-Campus"]) == pytest.approx(fig["per_sequence"]["TUD-Campus"]["HOTA"], abs=1e-12)
