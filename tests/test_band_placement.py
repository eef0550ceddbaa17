"""The band's auto placement (edge_app/inference/band_placement.py) on people of a synthetic
pinhole camera over a flat ground: exact geometry, so the rows are known without any video
or gt. A level camera makes height linear in the foot row: h = (H_person / H_camera) *
(foot_row - horizon row)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from edge_app.config import load_config
from edge_app.inference.band_placement import AutoBand, fit_ground, place_band

W, H = 768, 576
F = 700.0            # focal length, px
PERSON = 1.75        # m


def band(**kw):
    base = dataclasses.replace(load_config().detector.band, enabled=True, width=960, height=352,
                               placement="auto")
    return dataclasses.replace(base, **kw)


def people(cam_h: float, horizon: float, dists, x=None):
    """Boxes of people at ``dists`` metres in front of a level camera ``cam_h`` m high."""
    dists = np.asarray(dists, np.float64)
    feet = horizon + F * cam_h / dists
    heights = F * PERSON / dists
    xs = np.full(len(dists), W / 2) if x is None else np.asarray(x, np.float64)
    w = 0.41 * heights
    return np.column_stack([xs - w / 2, feet - heights, xs + w / 2, feet])


def seen_by_full_pass(boxes, scale, min_input_px):
    """The full pass finds the people at least ``min_input_px`` tall in its input."""
    return boxes[(boxes[:, 3] - boxes[:, 1]) * scale >= min_input_px]


def test_ground_fit_recovers_the_camera_and_ignores_a_stray_box():
    b = people(3.0, 60.0, np.linspace(6, 20, 30))
    b = np.vstack([b, [[10, 400, 60, 410]]])            # a 10 px false box low in the frame
    fit = fit_ground(b[:, 3], b[:, 3] - b[:, 1])
    assert fit.slope == pytest.approx(PERSON / 3.0, rel=0.02)
    assert fit.horizon == pytest.approx(60.0, abs=3.0)
    assert fit_ground([300, 300, 300], [50, 60, 70]) is None          # no spread of rows
    assert fit_ground([100, 200, 300, 400], [90, 70, 50, 30]) is None  # shrinking towards the camera


def test_a_raised_camera_gets_the_rows_where_the_full_pass_misses_people():
    scale = 640 / W
    everyone = people(3.0, 40.0, np.linspace(3.5, 60, 400))
    found = seen_by_full_pass(everyone, scale, 80)
    bs = band()
    rows, why = place_band(found[:, 3], found[:, 3] - found[:, 1], W, H, scale, bs)
    assert rows is not None, why
    top, bottom = rows[0] * H, rows[1] * H
    # analytic: slope = 1.75 / 3, horizon 40; the band ends at the feet of the floor height
    slope = PERSON / 3.0
    floor = np.quantile(found[:, 3] - found[:, 1], bs.auto_floor_quantile)
    assert bottom == pytest.approx(40.0 + floor / slope + bs.edge_px, abs=2.0)
    min_px = bs.auto_min_px * W / bs.width
    assert top == pytest.approx(40.0 + min_px / slope - min_px - bs.edge_px, abs=2.0)
    # every missed person between the floor and the smallest size worth finding lies in it
    h = everyone[:, 3] - everyone[:, 1]
    missed = everyone[(h * scale < 80) & (h >= min_px)]
    assert len(missed) > 50
    assert (missed[:, 1] >= top).all() and (missed[:, 3] <= bottom).all()
    assert "people, height = 0.583 x (foot row - 40)" in why


def test_a_small_zone_taller_than_the_graph_keeps_the_rows_nearest_the_floor():
    """A steep view (horizon far above the frame): the small people span more rows than the
    960x352 graph holds at its 1.25x; the band keeps the rows just above the floor."""
    scale = 640 / W
    feet = np.linspace(5, H - 5, 300)                      # people all over the frame
    everyone = people(10.0, -200.0, F * 10.0 / (feet + 200.0))
    found = seen_by_full_pass(everyone, scale, 80)
    bs = band()
    rows, why = place_band(found[:, 3], found[:, 3] - found[:, 1], W, H, scale, bs)
    top, bottom = rows[0] * H, rows[1] * H
    # the graph at its own scale, inside its margin: (960 - 2 * 16) / 768 = 1.208x, 320 rows of input
    nominal = (960 - 2 * bs.margin_px) / W
    assert bs.margin_px == 16
    assert bottom - top == pytest.approx(np.floor((352 - 2 * bs.margin_px) / nominal) - 2, abs=0.01)
    slope = PERSON / 10.0
    floor = np.quantile(found[:, 3] - found[:, 1], bs.auto_floor_quantile)
    assert bottom == pytest.approx(-200.0 + floor / slope + bs.edge_px, abs=2.0)
    assert top > 100                                        # the far rows above are left out
    assert "rows at the graph's 1.21x: from row" in why
    # letterboxed, those rows leave at least the margin of padding above and below them
    from edge_app.inference.pose import band_rows, letterbox
    y0, y1 = band_rows(H, dataclasses.replace(bs, top=rows[0], bottom=rows[1]))
    _, lb = letterbox(np.zeros((y1 - y0, W, 3), np.uint8), (bs.width, bs.height), bs.margin_px)
    assert lb.scale == pytest.approx(nominal)
    assert min(lb.pad_x, lb.pad_y) >= bs.margin_px
    assert lb.pad_y + (y1 - y0) * lb.scale <= bs.height - bs.margin_px + 0.5


def test_no_band_where_the_full_pass_finds_everyone_large():
    """A robot's camera at head height: people near and large (none below ~200 input px)."""
    scale = 640 / W
    b = people(1.6, 280.0, np.linspace(2.0, 5.0, 60))
    rows, why = place_band(b[:, 3], b[:, 3] - b[:, 1], W, H, scale, band())
    assert rows is None and why.startswith("the full pass finds everyone large (floor ")


def test_no_band_from_too_few_people_or_without_perspective():
    b = people(3.0, 40.0, np.linspace(8, 12, 5))
    rows, why = place_band(b[:, 3], b[:, 3] - b[:, 1], W, H, 640 / W, band())
    assert rows is None and why == "5 confident people seen, 15 needed"
    rng = np.random.default_rng(1)
    feet = rng.uniform(200, 500, 40)
    heights = 700.0 - feet + rng.normal(0, 5, 40)       # smaller lower in the frame: not a ground plane
    rows, why = place_band(feet, heights * 0.1, W, H, 640 / W, band())
    assert rows is None and why.startswith("no ground-plane perspective")


def _feed(auto, boxes_per_frame, scale=640 / W):
    for b in boxes_per_frame:
        auto.observe(b, np.full(len(b), 0.9), W, H, scale)


def test_auto_band_warms_up_then_places_and_holds_with_hysteresis():
    scale = 640 / W
    bs = band(auto_warmup_frames=10, auto_update_every=5)
    rng = np.random.default_rng(0)
    frames = [seen_by_full_pass(people(3.0, 40.0, rng.uniform(3.5, 40, 12)), scale, 80) for _ in range(40)]
    auto = AutoBand(bs)
    _feed(auto, frames[:9])
    assert auto.band() is None and auto.why == "warming up" and auto.placements == 0
    _feed(auto, frames[9:10])
    placed = auto.band()
    assert placed is not None and auto.placements == 1
    assert (placed.width, placed.height, placed.edge_px) == (bs.width, bs.height, bs.edge_px)
    _feed(auto, frames[10:40])                            # more of the same scene: it stays put
    assert auto.placements == 1 and auto.band() == placed
    # the camera is remounted higher: the people move down the frame; the band follows
    # once the new evidence dominates the kept samples
    auto2 = AutoBand(dataclasses.replace(bs, auto_samples=200))
    _feed(auto2, frames[:20])
    first = auto2.band()
    higher = [seen_by_full_pass(people(4.5, 10.0, rng.uniform(3.5, 40, 12)), scale, 80) for _ in range(40)]
    _feed(auto2, higher)
    assert auto2.placements >= 2 and auto2.band() != first


def test_a_sparse_scene_is_placed_on_the_frame_its_people_suffice():
    """One confident person a frame: the band is placed on the frame the 15th arrives, not at the
    next every-25-frames check (the far people would wait 5 s more for it)."""
    scale = 640 / W
    bs = band(auto_warmup_frames=10, auto_update_every=25)
    rng = np.random.default_rng(2)
    auto = AutoBand(bs)
    for k in range(1, 41):
        one = people(3.0, 40.0, rng.uniform(6, 14, 1))
        auto.observe(one, np.full(len(one), 0.9), W, H, scale)
        if len(auto._heights) < bs.auto_min_people:
            assert auto.band() is None
        elif auto.band() is not None:
            break
    assert len(auto._heights) == bs.auto_min_people and auto.band() is not None, auto.why
    assert auto.frames == k < 10 + 25


def test_the_small_people_gate_has_hysteresis():
    scale = 640 / W
    bs = band(auto_small_px=100.0, auto_hysteresis=0.05)
    b = people(3.0, 40.0, np.linspace(3.5, 12, 40))
    feet, h = b[:, 3], b[:, 3] - b[:, 1]
    floor_in = np.quantile(h, bs.auto_floor_quantile) * scale
    # a floor just above the gate: an off band stays off, an on band stays on
    at = dataclasses.replace(bs, auto_small_px=floor_in / 1.02)
    assert place_band(feet, h, W, H, scale, at, was_on=False)[0] is None
    assert place_band(feet, h, W, H, scale, at, was_on=True)[0] is not None
    # far beyond the margin either way: the gate decides alone
    assert place_band(feet, h, W, H, scale, dataclasses.replace(bs, auto_small_px=floor_in / 1.2),
                      was_on=True)[0] is None
    assert place_band(feet, h, W, H, scale, dataclasses.replace(bs, auto_small_px=floor_in * 1.2),
                      was_on=False)[0] is not None


def test_low_scores_and_boxes_cut_by_the_frame_do_not_enter_the_fit():
    auto = AutoBand(band(auto_warmup_frames=1))
    good = people(3.0, 40.0, np.linspace(4, 30, 20))
    cut = np.array([[100, 300, 140, H], [200, 0, 240, 80]], np.float64)   # bottom edge / top edge
    boxes = np.vstack([good, cut, good[:5]])
    scores = np.r_[np.full(len(good) + 2, 0.9), np.full(5, 0.3)]
    auto.observe(boxes, scores, W, H, 640 / W)
    assert len(auto._feet) == len(good)


def test_letterbox_keeps_its_margin_on_every_side():
    """The band's rows are letterboxed inside a margin of padding: the frame's width no longer
    fills the 960-wide graph (768 x 1.25), nor do tall rows fill its height."""
    from edge_app.inference.pose import PAD_VALUE, letterbox

    img = np.full((260, W, 3), 200, np.uint8)
    blob, lb = letterbox(img, (960, 352), 16)
    assert lb.scale == pytest.approx(min(320 / 260, 928 / W))
    grey = PAD_VALUE / 255.0
    content = np.argwhere(np.abs(blob[0, 0] - grey) > 1e-3)
    (r0, c0), (r1, c1) = content.min(0), content.max(0)
    assert min(r0, c0) >= 16 and r1 <= 352 - 17 and c1 <= 960 - 17
    _, flush = letterbox(img, (960, 352))                  # no margin: the width fills the graph
    assert flush.scale == pytest.approx(1.25) and flush.pad_x == 0
    tall = np.full((300, W, 3), 200, np.uint8)              # rows that would fill the height
    _, lt = letterbox(tall, (960, 352), 16)
    assert lt.scale == pytest.approx(320 / 300) and lt.pad_y >= 16


def test_the_same_frames_place_the_same_band_twice():
    """Deterministic: two cameras fed the same frames place the same rows on the same frames."""
    scale = 640 / W
    rng = np.random.default_rng(3)
    frames = [seen_by_full_pass(people(3.0, 40.0, rng.uniform(3.5, 40, 8)), scale, 80) for _ in range(120)]
    runs = []
    for _ in range(2):
        auto, seen = AutoBand(band(auto_warmup_frames=10, auto_update_every=7, auto_hysteresis=0.0)), []
        for b in frames:
            auto.observe(b, np.full(len(b), 0.9), W, H, scale)
            seen.append(auto.current)
        runs.append((seen, auto.placements, auto.why))
    assert runs[0] == runs[1] and runs[0][0][-1] is not None
