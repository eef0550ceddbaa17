"""Memory manager invariants: bounds, replacement, eviction, serving without repeats, pseudo-negatives."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from edge_app.reid.memory import MemoryManager, SampleStore, part_similarity
from edge_app.reid.settings import MemorySettings

P, D = 6, 16


def unit(rng, n=1):
    f = rng.normal(0, 1, (n, P, D))
    return f / np.linalg.norm(f, axis=2, keepdims=True)


def test_similarity_is_visibility_weighted():
    rng = np.random.default_rng(0)
    a = unit(rng)[0]
    b = a.copy()
    b[3] = -a[3]                     # part 3 opposite
    vis = np.ones(P)
    sim = part_similarity(a, vis, b[None], vis[None])[0]
    assert sim == pytest.approx((5 - 1) / 6)
    vis_b = vis.copy(); vis_b[3] = 0.0   # hidden in one of them: does not count
    assert part_similarity(a, vis, b[None], vis_b[None])[0] == pytest.approx(1.0)
    assert part_similarity(a, np.zeros(P), b[None], vis[None])[0] == -np.inf


def test_similar_sample_replaces_and_counts():
    rng = np.random.default_rng(1)
    store = SampleStore(5, delta_sim=0.75, managed=True)
    base = unit(rng, 3)
    vis = np.ones(P)
    for f in base:
        assert store.insert(f, vis) == "added"
    near = base[1] + rng.normal(0, 0.05, (P, D))
    near /= np.linalg.norm(near, axis=1, keepdims=True)
    assert store.insert(near, vis) == "replaced"
    assert len(store) == 3 and store.counts[:3].tolist() == [0, 1, 0]
    np.testing.assert_allclose(store.feats[1], near, atol=1e-6)


def test_full_store_evicts_least_replaced_oldest_first():
    rng = np.random.default_rng(2)
    store = SampleStore(3, delta_sim=0.9, managed=True)
    vis = np.ones(P)
    s = unit(rng, 6)
    for f in s[:3]:
        store.insert(f, vis)
    store.insert(s[0] * 1.0, vis)             # replaces slot 0 (count 1)
    assert store.insert(s[3], vis) == "evicted"  # slot 1 (count 0, oldest) goes
    np.testing.assert_allclose(store.feats[1], s[3], atol=1e-6)
    assert store.insert(s[4], vis) == "evicted"  # then slot 2
    np.testing.assert_allclose(store.feats[2], s[4], atol=1e-6)
    assert len(store) == 3 and store.counts[0] == 1


def test_fifo_ablation_never_replaces():
    store = SampleStore(3, delta_sim=0.75, managed=False)
    rng = np.random.default_rng(3)
    f = unit(rng)[0]
    vis = np.ones(P)
    outcomes = [store.insert(f, vis) for _ in range(5)]
    assert outcomes == ["added"] * 3 + ["evicted"] * 2 and store.counts.sum() == 0


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 12), st.integers(0, 60), st.floats(-1.0, 1.0))
def test_bounds_and_serving_without_repeats(cap, n, delta):
    rng = np.random.default_rng(n)
    store = SampleStore(cap, delta_sim=delta, managed=True)
    feats = unit(rng, n)
    for f in feats:
        store.insert(f, rng.uniform(0.0, 1.0, P))
        assert len(store) <= cap
    if not len(store):
        return
    served = [int(store.uid[store.serve(rng)]) for _ in range(len(store))]
    assert len(set(served)) == len(store)        # every sample once before any repeat
    again = int(store.uid[store.serve(rng)])      # the next cycle starts
    assert again in served


def test_replaced_sample_is_served_again_in_the_same_cycle():
    rng = np.random.default_rng(4)
    store = SampleStore(3, delta_sim=0.75, managed=True)
    vis = np.ones(P)
    s = unit(rng, 3)
    for f in s:
        store.insert(f, vis)
    first = store.serve(rng)
    store.insert(store.feats[first].copy(), vis)   # new content in the served slot
    rest = {store.serve(rng) for _ in range(3)}
    assert rest == {0, 1, 2}


def test_pseudo_negative_rule():
    rng = np.random.default_rng(5)
    mem = MemoryManager(MemorySettings(size=10, beta=0.1, pseudo_sigma=0.01), rng)
    assert mem.next_pair() is None                # no positive yet
    mem.add(unit(rng)[0], np.ones(P), positive=True)
    pairs = [mem.next_pair() for _ in range(20)]
    assert all(p.pseudo for p in pairs)           # always while there is no negative
    assert np.std(pairs[0].neg_feats) == pytest.approx(0.01, rel=0.2)
    assert abs(pairs[0].neg_feats.mean()) < 0.005
    for f in unit(rng, 5):
        mem.add(f, np.ones(P), positive=False)
    share = np.mean([mem.next_pair().pseudo for _ in range(4000)])
    assert share == pytest.approx(0.1, abs=0.02)  # then with probability beta
    off = MemoryManager(MemorySettings(size=10, pseudo_negatives=False), rng)
    off.add(unit(rng)[0], np.ones(P), positive=True)
    assert off.next_pair() is None                # ablation: waits for a real negative
    off.add(unit(rng)[0], np.ones(P), positive=False)
    assert not off.next_pair().pseudo


def test_shape_mismatch_is_an_error():
    store = SampleStore(3, 0.75, True)
    store.insert(np.zeros((P, D)), np.ones(P))
    with pytest.raises(ValueError, match="shape"):
        store.insert(np.zeros((P, D + 1)), np.ones(P))
