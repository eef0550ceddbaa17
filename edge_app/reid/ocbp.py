"""One-class body-part transformer (OCBP step 5) in numpy: forward, backward, AdamW, BCE.

Input: part embeddings ``[B, P, D]`` and visibility ``[B, P]``. Tokens are the parts
projected to ``d_model``, a learnt [CLS] token in front, fixed sinusoidal positions
added; ``layers`` pre-LN encoder layers (multi-head self-attention whose keys are masked
by visibility, ReLU feed-forward); LayerNorm + 2-layer MLP on [CLS] -> one logit, the
target probability after a sigmoid. Trained with BCE (positive weight) and AdamW with
global gradient-norm clipping. Parameters live in a flat ``dict[str, ndarray]`` so a
snapshot is a dict copy and the ONNX graph (export/ocbp_graph.py) takes them as inputs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Optional

import numpy as np

from edge_app.reid.settings import ModelSettings

LN_EPS = 1e-5  # torch.nn.LayerNorm default


def sinusoid_positions(n: int, d: int) -> np.ndarray:
    """Fixed sinusoidal position table ``[n, d]`` (Vaswani et al. 2017)."""
    pos = np.arange(n)[:, None]
    i = np.arange(d)[None, :]
    angle = pos / np.power(10000.0, (2 * (i // 2)) / d)
    return np.where(i % 2 == 0, np.sin(angle), np.cos(angle))


def param_shapes(in_dim: int, s: ModelSettings) -> dict:
    d, f, hh = s.d_model, s.ffn_mult * s.d_model, s.head_hidden
    shapes = {"w_in": (in_dim, d), "b_in": (d,), "cls": (d,)}
    for l in range(s.layers):
        shapes.update({f"l{l}.ln1_g": (d,), f"l{l}.ln1_b": (d,),
                       f"l{l}.wq": (d, d), f"l{l}.bq": (d,), f"l{l}.wk": (d, d), f"l{l}.bk": (d,),
                       f"l{l}.wv": (d, d), f"l{l}.bv": (d,), f"l{l}.wo": (d, d), f"l{l}.bo": (d,),
                       f"l{l}.ln2_g": (d,), f"l{l}.ln2_b": (d,),
                       f"l{l}.w1": (d, f), f"l{l}.b1": (f,), f"l{l}.w2": (f, d), f"l{l}.b2": (d,)})
    shapes.update({"lnf_g": (d,), "lnf_b": (d,), "wh1": (d, hh), "bh1": (hh,), "wh2": (hh, 1), "bh2": (1,)})
    return shapes


def init_params(in_dim: int, s: ModelSettings, rng: np.random.Generator, dtype=np.float32) -> dict:
    """LeCun-normal weights (std = init_gain / sqrt(fan_in)), zero biases, unit LayerNorm
    gains, a [CLS] token of unit per-dimension scale."""
    params = {}
    for name, shape in param_shapes(in_dim, s).items():
        short = name.split(".")[-1]
        if short.endswith("_g"):
            params[name] = np.ones(shape, dtype)
        elif short.startswith("b") or short.endswith("_b"):
            params[name] = np.zeros(shape, dtype)
        elif name == "cls":
            params[name] = rng.normal(0.0, 1.0, shape).astype(dtype)
        else:
            params[name] = rng.normal(0.0, s.init_gain / math.sqrt(shape[0]), shape).astype(dtype)
    return params


# ------------------------------------------------------------------ building blocks

def _ln(x, g, b):
    mu = x.mean(-1, keepdims=True)
    xc = x - mu
    rstd = 1.0 / np.sqrt((xc * xc).mean(-1, keepdims=True) + LN_EPS)
    xhat = xc * rstd
    return xhat * g + b, (xhat, rstd, g)


def _ln_back(dy, cache):
    xhat, rstd, g = cache
    n = xhat.shape[-1]
    dxhat = dy * g
    dx = rstd / n * (n * dxhat - dxhat.sum(-1, keepdims=True) - xhat * (dxhat * xhat).sum(-1, keepdims=True))
    axes = tuple(range(dy.ndim - 1))
    return dx, (dy * xhat).sum(axes), dy.sum(axes)


def _split(x, heads):
    b, t, d = x.shape
    return x.reshape(b, t, heads, d // heads).transpose(0, 2, 1, 3)


def _merge(x):
    b, h, t, dh = x.shape
    return x.transpose(0, 2, 1, 3).reshape(b, t, h * dh)


def key_mask(vis: np.ndarray, threshold: float = 0.0) -> np.ndarray:
    """``[B, 1+P]`` True where a token may be attended to: [CLS] always, parts when visible."""
    return np.concatenate([np.ones((vis.shape[0], 1), bool), vis > threshold], axis=1)


def forward(params: dict, feats: np.ndarray, vis: np.ndarray, heads: int, keep: bool = False):
    """Logits ``[B]``; with ``keep`` also the cache :func:`backward` needs."""
    p = params
    dtype = p["w_in"].dtype
    x_in = np.asarray(feats, dtype)
    bsz, nparts, _ = x_in.shape
    d = p["cls"].shape[0]
    layers = sum(1 for k in p if k.endswith(".wq"))
    # Parts are L2-normalised: sqrt(D) gives them unit scale per dimension, like the positions.
    x_in = x_in * math.sqrt(x_in.shape[-1])
    h = x_in @ p["w_in"] + p["b_in"]
    x = np.concatenate([np.broadcast_to(p["cls"], (bsz, 1, d)), h], axis=1)
    x = x + sinusoid_positions(nparts + 1, d).astype(dtype)
    allowed = key_mask(np.asarray(vis))[:, None, None, :]            # [B,1,1,T]
    scale = 1.0 / math.sqrt(d // heads)
    caches = []
    for l in range(layers):
        q_ = f"l{l}."
        a, ln1 = _ln(x, p[q_ + "ln1_g"], p[q_ + "ln1_b"])
        q = _split(a @ p[q_ + "wq"] + p[q_ + "bq"], heads)
        k = _split(a @ p[q_ + "wk"] + p[q_ + "bk"], heads)
        v = _split(a @ p[q_ + "wv"] + p[q_ + "bv"], heads)
        s = np.where(allowed, (q @ k.transpose(0, 1, 3, 2)) * scale, -np.inf)
        s = s - s.max(-1, keepdims=True)
        e = np.exp(s)
        att = e / e.sum(-1, keepdims=True)
        o = _merge(att @ v)
        x = x + o @ p[q_ + "wo"] + p[q_ + "bo"]
        a2, ln2 = _ln(x, p[q_ + "ln2_g"], p[q_ + "ln2_b"])
        u = a2 @ p[q_ + "w1"] + p[q_ + "b1"]
        r = np.maximum(u, 0.0)
        x = x + r @ p[q_ + "w2"] + p[q_ + "b2"]
        caches.append((a, ln1, q, k, v, att, o, a2, ln2, u, r))
    c, lnf = _ln(x[:, 0], p["lnf_g"], p["lnf_b"])
    hu = c @ p["wh1"] + p["bh1"]
    hr = np.maximum(hu, 0.0)
    logits = (hr @ p["wh2"] + p["bh2"])[:, 0]
    if not keep:
        return logits
    return logits, {"x_in": x_in, "caches": caches, "c": c, "lnf": lnf, "hu": hu, "hr": hr,
                    "heads": heads, "scale": scale, "shape": x.shape}


def backward(params: dict, cache: dict, dlogits: np.ndarray) -> dict:
    """Gradients of every parameter given d(loss)/d(logits) ``[B]``."""
    p = params
    g = {}
    heads, scale = cache["heads"], cache["scale"]
    dout = np.asarray(dlogits, p["w_in"].dtype)[:, None]            # [B,1]
    g["wh2"] = cache["hr"].T @ dout
    g["bh2"] = dout.sum(0)
    dhr = dout @ p["wh2"].T
    dhu = dhr * (cache["hu"] > 0)
    g["wh1"] = cache["c"].T @ dhu
    g["bh1"] = dhu.sum(0)
    dc = dhu @ p["wh1"].T
    dx0, g["lnf_g"], g["lnf_b"] = _ln_back(dc, cache["lnf"])
    dx = np.zeros(cache["shape"], dx0.dtype)
    dx[:, 0] = dx0
    for l in reversed(range(len(cache["caches"]))):
        q_ = f"l{l}."
        a, ln1, q, k, v, att, o, a2, ln2, u, r = cache["caches"][l]
        # feed-forward residual
        g[q_ + "w2"] = np.einsum("btf,btd->fd", r, dx)
        g[q_ + "b2"] = dx.sum((0, 1))
        du = (dx @ p[q_ + "w2"].T) * (u > 0)
        g[q_ + "w1"] = np.einsum("btd,btf->df", a2, du)
        g[q_ + "b1"] = du.sum((0, 1))
        da2 = du @ p[q_ + "w1"].T
        dln, g[q_ + "ln2_g"], g[q_ + "ln2_b"] = _ln_back(da2, ln2)
        dx = dx + dln
        # attention residual
        g[q_ + "wo"] = np.einsum("bti,btj->ij", o, dx)
        g[q_ + "bo"] = dx.sum((0, 1))
        do = _split(dx @ p[q_ + "wo"].T, heads)
        datt = do @ v.transpose(0, 1, 3, 2)
        dv = att.transpose(0, 1, 3, 2) @ do
        ds = att * (datt - (datt * att).sum(-1, keepdims=True)) * scale   # masked entries: att = 0
        dq = ds @ k
        dk = ds.transpose(0, 1, 3, 2) @ q
        da = np.zeros_like(a)
        for name, dm in (("q", dq), ("k", dk), ("v", dv)):
            dm = _merge(dm)
            g[q_ + "w" + name] = np.einsum("bti,btj->ij", a, dm)
            g[q_ + "b" + name] = dm.sum((0, 1))
            da += dm @ p[q_ + "w" + name].T
        dln, g[q_ + "ln1_g"], g[q_ + "ln1_b"] = _ln_back(da, ln1)
        dx = dx + dln
    g["cls"] = dx[:, 0].sum(0)
    dh = dx[:, 1:]
    g["w_in"] = np.einsum("bpi,bpj->ij", cache["x_in"], dh)
    g["b_in"] = dh.sum((0, 1))
    return g


def bce_with_logits(logits: np.ndarray, labels: np.ndarray, pos_weight: float) -> tuple:
    """Mean BCE ``-[w y log s(z) + (1-y) log(1-s(z))]`` (torch's BCEWithLogitsLoss) and d/dz."""
    z = np.asarray(logits)
    y = np.asarray(labels, z.dtype)
    log_sig = -np.logaddexp(0.0, -z)          # log sigmoid(z), stable
    log_1m = -np.logaddexp(0.0, z)            # log (1 - sigmoid(z))
    loss = -(pos_weight * y * log_sig + (1.0 - y) * log_1m).mean()
    sig = 1.0 / (1.0 + np.exp(-z))
    dz = (-pos_weight * y * (1.0 - sig) + (1.0 - y) * sig) / len(z)
    return float(loss), dz


def sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(z)))


def clip_grad_norm(grads: dict, max_norm: float) -> float:
    """Scale all gradients so their global L2 norm is at most ``max_norm`` (torch's rule)."""
    total = math.sqrt(sum(float(np.sum(g * g)) for g in grads.values()))
    if max_norm > 0 and math.isfinite(total):
        coef = max_norm / (total + 1e-6)
        if coef < 1.0:
            for g in grads.values():
                g *= coef
    return total


class AdamW:
    """Decoupled weight decay Adam, the update torch.optim.AdamW makes."""

    def __init__(self, lr: float, betas=(0.9, 0.999), eps: float = 1e-8, weight_decay: float = 1e-2):
        self.lr, self.b1, self.b2 = lr, float(betas[0]), float(betas[1])
        self.eps, self.wd = eps, weight_decay
        self.t = 0
        self.m: dict = {}
        self.v: dict = {}

    def step(self, params: dict, grads: dict) -> None:
        self.t += 1
        bc1 = 1.0 - self.b1 ** self.t
        bc2 = 1.0 - self.b2 ** self.t
        for name, w in params.items():
            gr = grads[name]
            m = self.m.setdefault(name, np.zeros_like(w))
            v = self.v.setdefault(name, np.zeros_like(w))
            w *= 1.0 - self.lr * self.wd
            m *= self.b1
            m += (1.0 - self.b1) * gr
            v *= self.b2
            v += (1.0 - self.b2) * gr * gr
            w -= (self.lr / bc1) * m / (np.sqrt(v) / math.sqrt(bc2) + self.eps)

    def state(self) -> tuple:
        return self.t, {k: a.copy() for k, a in self.m.items()}, {k: a.copy() for k, a in self.v.items()}

    def restore(self, state: tuple) -> None:
        self.t, m, v = state
        self.m = {k: a.copy() for k, a in m.items()}
        self.v = {k: a.copy() for k, a in v.items()}


@dataclass(frozen=True)
class Weights:
    """An immutable snapshot of the online weights, handed from the trainer to the scorer."""

    params: MappingProxyType
    heads: int
    version: int
    steps: int
    generation: int = 0

    def score(self, feats: np.ndarray, vis: np.ndarray) -> np.ndarray:
        """Target probability of each of ``N`` candidates ``[N, P, D]``."""
        if len(feats) == 0:
            return np.zeros(0, np.float32)
        return sigmoid(forward(self.params, feats, vis, self.heads)).astype(np.float32)


def freeze(params: dict) -> MappingProxyType:
    out = {}
    for k, a in params.items():
        c = a.copy()
        c.flags.writeable = False
        out[k] = c
    return MappingProxyType(out)


@dataclass
class OnlineTrainer:
    """Weights + optimiser; ``step`` trains on one (positive, negative) pair."""

    in_dim: int
    settings: ModelSettings
    dtype: type = np.float32
    generation: int = 0
    rng: Optional[np.random.Generator] = None
    params: dict = field(init=False)
    steps: int = field(init=False, default=0)
    diverged: int = field(init=False, default=0)
    last_loss: float = field(init=False, default=float("nan"))

    def __post_init__(self):
        if self.rng is None:
            self.rng = np.random.default_rng(self.settings.seed)
        self.params = init_params(self.in_dim, self.settings, self.rng, self.dtype)
        s = self.settings
        self.opt = AdamW(s.lr, tuple(s.betas), s.eps, s.weight_decay)
        self._version = 0

    def step(self, pos_feats, pos_vis, neg_feats, neg_vis) -> Optional[float]:
        """One AdamW step on the batch (positive, negative); returns the loss, or None when
        the step diverged (non-finite loss, gradients or weights): the last good weights
        and optimiser state are then restored."""
        feats = np.stack([pos_feats, neg_feats]).astype(self.dtype)
        vis = np.stack([pos_vis, neg_vis])
        labels = np.array([1.0, 0.0], self.dtype)
        good_params = {k: a.copy() for k, a in self.params.items()}
        good_opt = self.opt.state()
        with np.errstate(all="ignore"):
            logits, cache = forward(self.params, feats, vis, self.settings.heads, keep=True)
            loss, dz = bce_with_logits(logits, labels, self.settings.pos_weight)
            ok = math.isfinite(loss)
            if ok:
                grads = backward(self.params, cache, dz)
                total = clip_grad_norm(grads, self.settings.grad_clip)
                ok = math.isfinite(total)
            if ok:
                self.opt.step(self.params, grads)
                ok = all(np.all(np.isfinite(a)) for a in self.params.values())
        if not ok:
            self.params = good_params
            self.opt.restore(good_opt)
            self.diverged += 1
            return None
        self.steps += 1
        self.last_loss = loss
        return loss

    def snapshot(self) -> Weights:
        self._version += 1
        return Weights(freeze(self.params), self.settings.heads, self._version, self.steps, self.generation)


class OnnxScorer:
    """Scores candidates with onnxruntime on the exported OCBP graph, feeding the current
    online weights as graph inputs (export/ocbp_graph.py)."""

    def __init__(self, session):
        self.session = session
        self.names = [i.name for i in session.get_inputs()]

    def score(self, weights: Weights, feats: np.ndarray, vis: np.ndarray) -> np.ndarray:
        if len(feats) == 0:
            return np.zeros(0, np.float32)
        feed = {"parts": np.asarray(feats, np.float32), "visibility": np.asarray(vis, np.float32)}
        for n in self.names:
            if n not in feed:
                feed[n] = np.asarray(weights.params[n], np.float32)
        return self.session.run(["probability"], feed)[0].reshape(-1)
