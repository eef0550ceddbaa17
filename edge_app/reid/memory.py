"""OCBP memory manager: bounded positive and negative stores of body-part samples.

Insert: a new sample replaces its most similar stored sample when their
visibility-weighted part cosine similarity exceeds ``delta_sim`` (the slot's replacement
count goes up), else it is added; when a store is full, the least-replaced sample (the
oldest among equals) is evicted first. Serve: (positive, negative) pairs, each store
handing out every sample once before any repeats; with probability ``beta``, and always
while there is no negative, the negative is a pseudo-negative drawn from a zero-mean
Gaussian in feature space. ``managed=False`` is the FIFO ablation (no replacement, the
oldest goes).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from edge_app.reid.settings import MemorySettings


def part_similarity(feats: np.ndarray, vis: np.ndarray, store_feats: np.ndarray,
                    store_vis: np.ndarray) -> np.ndarray:
    """Visibility-weighted mean part cosine similarity of one sample to each of ``n`` stored.

    ``feats`` [P, D] and ``store_feats`` [n, P, D] hold L2-normalised (or zero) part
    embeddings; parts seen in only one of the two do not count. ``-inf`` where no part is
    seen in both."""
    cos = np.einsum("pd,npd->np", feats, store_feats)
    w = vis[None, :] * store_vis
    total = w.sum(axis=1)
    sim = np.full(len(store_feats), -np.inf)
    ok = total > 0
    sim[ok] = (w[ok] * cos[ok]).sum(axis=1) / total[ok]
    return sim


class SampleStore:
    """``capacity`` samples with replacement counts and a serve-without-repeats cycle."""

    def __init__(self, capacity: int, delta_sim: float, managed: bool):
        self.capacity = capacity
        self.delta_sim = delta_sim
        self.managed = managed
        self.feats: Optional[np.ndarray] = None  # [capacity, P, D], allocated on the first sample
        self.vis: Optional[np.ndarray] = None
        self.counts = np.zeros(capacity, np.int64)   # replacements per slot
        self.born = np.zeros(capacity, np.int64)     # insertion order, for ties and FIFO
        self.uid = np.zeros(capacity, np.int64)      # changes whenever a slot's content changes
        self.size = 0
        self._clock = 0
        self._served: set = set()
        self.stats = {"added": 0, "replaced": 0, "evicted": 0}

    def __len__(self) -> int:
        return self.size

    def insert(self, feats: np.ndarray, vis: np.ndarray) -> str:
        """Store one sample; returns "replaced", "added" or "evicted" (added after an eviction)."""
        if self.feats is None:
            self.feats = np.zeros((self.capacity,) + feats.shape, np.float32)
            self.vis = np.zeros((self.capacity,) + vis.shape, np.float32)
        elif feats.shape != self.feats.shape[1:]:
            raise ValueError(f"sample shape {feats.shape} differs from the store's {self.feats.shape[1:]}")
        self._clock += 1
        n = self.size
        if self.managed and n:
            sim = part_similarity(feats, vis, self.feats[:n], self.vis[:n])
            best = int(np.argmax(sim))
            if sim[best] > self.delta_sim:
                self._put(best, feats, vis)
                self.counts[best] += 1
                self.stats["replaced"] += 1
                return "replaced"
        outcome = "added"
        if n < self.capacity:
            slot = n
            self.size += 1
        else:
            if self.managed:  # least replaced, oldest first among equals
                slot = int(np.lexsort((self.born[:n], self.counts[:n]))[0])
            else:
                slot = int(np.argmin(self.born[:n]))
            outcome = "evicted"
            self.stats["evicted"] += 1
        self._put(slot, feats, vis)
        self.counts[slot] = 0
        self.stats["added"] += 1
        return outcome

    def _put(self, slot: int, feats, vis):
        self.feats[slot] = feats
        self.vis[slot] = vis
        self.born[slot] = self._clock
        self.uid[slot] = self._clock

    def serve(self, rng: np.random.Generator) -> int:
        """A slot not served since the cycle began; a new cycle starts when all were served."""
        if not self.size:
            raise LookupError("serve from an empty store")
        uids = self.uid[:self.size]
        fresh = np.flatnonzero([u not in self._served for u in uids])
        if not fresh.size:
            self._served.clear()
            fresh = np.arange(self.size)
        slot = int(rng.choice(fresh))
        self._served.add(int(uids[slot]))
        # Forget uids that were overwritten so the set stays bounded by the capacity.
        self._served &= set(int(u) for u in uids)
        return slot


@dataclass(frozen=True)
class Pair:
    """One training pair; ``pseudo`` marks a Gaussian pseudo-negative."""

    pos_feats: np.ndarray
    pos_vis: np.ndarray
    neg_feats: np.ndarray
    neg_vis: np.ndarray
    pseudo: bool


class MemoryManager:
    """The two stores plus pair serving (see module doc)."""

    def __init__(self, settings: MemorySettings, rng: Optional[np.random.Generator] = None):
        self.settings = settings
        self.rng = rng if rng is not None else np.random.default_rng()
        self.positives = SampleStore(settings.size, settings.delta_sim, settings.managed)
        self.negatives = SampleStore(settings.size, settings.delta_sim, settings.managed)
        self.pseudo_served = 0

    def add(self, feats: np.ndarray, vis: np.ndarray, positive: bool) -> str:
        store = self.positives if positive else self.negatives
        return store.insert(np.asarray(feats, np.float32), np.asarray(vis, np.float32))

    def pseudo_negative(self, like_feats: np.ndarray) -> tuple:
        """Zero-mean Gaussian part features (all parts visible)."""
        f = self.rng.normal(0.0, self.settings.pseudo_sigma, like_feats.shape).astype(np.float32)
        return f, np.ones(like_feats.shape[0], np.float32)

    def next_pair(self) -> Optional[Pair]:
        """The next (positive, negative) pair, or None while there is no positive (or no
        negative, when pseudo-negatives are off)."""
        if not len(self.positives) or (not self.settings.pseudo_negatives and not len(self.negatives)):
            return None
        p = self.positives.serve(self.rng)
        pf, pv = self.positives.feats[p].copy(), self.positives.vis[p].copy()
        use_pseudo = self.settings.pseudo_negatives and (
            not len(self.negatives) or self.rng.random() < self.settings.beta)
        if use_pseudo:
            nf, nv = self.pseudo_negative(pf)
            self.pseudo_served += 1
            return Pair(pf, pv, nf, nv, True)
        n = self.negatives.serve(self.rng)
        return Pair(pf, pv, self.negatives.feats[n].copy(), self.negatives.vis[n].copy(), False)

    def stats(self) -> dict:
        return {"positives": len(self.positives), "negatives": len(self.negatives),
                "pos": dict(self.positives.stats), "neg": dict(self.negatives.stats),
                "pseudo_served": self.pseudo_served}
