"""Body parts: regions from keypoints / box bands, visibility, occlusion, never NaN."""
import numpy as np
import pytest

from edge_app.reid.parts import NUM_PARTS, PART_NAMES, finite_sample, part_features, part_regions, pool_parts
from edge_app.reid.settings import PartSettings

S = PartSettings()
IMG = (480, 640, 3)
BOX = np.array([200.0, 40.0, 300.0, 440.0])


def standing_keypoints(conf=0.9):
    """A person filling BOX: head at the top, ankles at the bottom (COCO order)."""
    x0, y0, w, h = 200.0, 40.0, 100.0, 400.0
    rel = [(0.5, 0.06), (0.45, 0.05), (0.55, 0.05), (0.4, 0.06), (0.6, 0.06),
           (0.3, 0.2), (0.7, 0.2), (0.25, 0.35), (0.75, 0.35), (0.25, 0.48), (0.75, 0.48),
           (0.38, 0.52), (0.62, 0.52), (0.38, 0.72), (0.62, 0.72), (0.38, 0.93), (0.62, 0.93)]
    return np.array([[x0 + u * w, y0 + v * h, conf] for u, v in rel], np.float32)


def test_regions_follow_the_body():
    regions, vis = part_regions(BOX, standing_keypoints(), IMG, S)
    r = dict(zip(PART_NAMES, regions))
    assert np.all(vis > 0.8)
    assert r["head"][3] < r["torso"][3] < r["legs"][3] <= r["feet"][3]
    assert r["head"][1] == 0.0 and r["feet"][3] == 1.0
    assert r["feet"][1] > 0.8 and r["head"][3] < 0.25


def test_feature_map_pooling_picks_the_region():
    c, gh, gw = 3, 8, 4
    fmap = np.zeros((c, gh, gw), np.float32)
    fmap[0, :2] = 1.0          # channel 0 lives in the top rows (head)
    fmap[1, 6:] = 1.0          # channel 1 in the bottom rows (feet)
    fmap[2] = 0.1
    feats, vis = part_features(fmap, BOX, standing_keypoints(), IMG, S)
    assert feats.shape == (NUM_PARTS, c) and vis.shape == (NUM_PARTS,)
    head, feet = feats[1], feats[5]
    assert head[0] > 0.9 and head[1] == 0.0
    assert feet[1] > 0.9 and feet[0] == 0.0
    np.testing.assert_allclose(np.linalg.norm(feats, axis=1), 1.0, atol=1e-6)


def test_occluded_keypoints_make_parts_invisible():
    kp = standing_keypoints()
    kp[11:, 2] = 0.05                      # hips and below occluded
    feats, vis = part_features(np.random.default_rng(0).normal(size=(16, 8, 4)), BOX, kp, IMG, S)
    assert vis[PART_NAMES.index("legs")] == 0 and vis[PART_NAMES.index("feet")] == 0
    assert vis[PART_NAMES.index("head")] > 0 and vis[0] > 0
    assert np.all(feats[4:] == 0) and np.all(np.isfinite(feats))


def test_missing_keypoints_nan_keypoints_and_all_hidden():
    rng = np.random.default_rng(1)
    fmap = rng.normal(size=(16, 8, 4)).astype(np.float32)
    kp = standing_keypoints()
    kp[:5] = np.nan                        # NaN keypoints -> head invisible, never NaN out
    feats, vis = part_features(fmap, BOX, kp, IMG, S)
    assert vis[1] == 0 and np.all(np.isfinite(feats))
    hidden = standing_keypoints(conf=0.0)  # nothing seen: only the foreground remains
    feats, vis = part_features(fmap, BOX, hidden, IMG, S)
    assert vis[0] == 1.0 and np.all(vis[1:] == 0) and np.all(np.isfinite(feats))
    feats, vis = part_features(fmap, BOX, None, IMG, S)   # no keypoints at all: box bands
    assert np.all(vis == 1.0) and finite_sample(feats, vis)


def test_box_half_outside_the_image_lowers_visibility():
    box = np.array([200.0, 240.0, 300.0, 640.0])          # bottom half below a 480-px image
    feats, vis = part_features(np.ones((4, 8, 4)), box, None, IMG, S)
    assert vis[0] == pytest.approx(0.6)                   # 240 of 400 px inside
    assert vis[PART_NAMES.index("feet")] == 0 and vis[PART_NAMES.index("head")] == 1.0
    outside = np.array([700.0, 0.0, 800.0, 100.0])
    feats, vis = part_features(np.ones((4, 8, 4)), outside, None, IMG, S)
    assert np.all(vis == 0) and np.all(feats == 0) and not finite_sample(feats, vis)


def test_nan_feature_map_is_not_hidden():
    fmap = np.ones((4, 8, 4), np.float32)
    fmap[:, 0, 0] = np.nan
    feats, vis = part_features(fmap, BOX, None, IMG, S)
    assert not finite_sample(feats, vis)                  # the caller drops and counts it


def test_small_region_still_pools_from_a_cell():
    regions = np.array([[0.1, 0.1, 0.12, 0.12]])
    fmap = np.arange(2 * 8 * 4, dtype=np.float32).reshape(2, 8, 4) + 1
    out = pool_parts(fmap, regions, np.ones(1))
    ref = fmap[:, 0, 0] / np.linalg.norm(fmap[:, 0, 0])
    np.testing.assert_allclose(out[0], ref, atol=1e-6)
