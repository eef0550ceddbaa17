"""Export the OCBP transformer's forward pass to ONNX (FP32 + FP16), weights as graph inputs.

The online weights change every training step, so they are not baked in: every
parameter of edge_app.reid.ocbp is a graph input of the same name, next to ``parts``
[B, P, D] and ``visibility`` [B, P]; the output is ``probability`` [B]. The scorer feeds
the current snapshot (edge_app.reid.ocbp.OnnxScorer). Parity with the numpy forward is
measured here and recorded in the manifest.
"""
from __future__ import annotations

import io
import logging
import math
from pathlib import Path

import numpy as np

from edge_app.inference.manifest import sha256_file
from edge_app.reid import ocbp
from edge_app.reid.parts import NUM_PARTS
from export.fp16 import to_fp16_model
from export.manifest_entry import cached_entries, io_spec, merge_manifest_entries
from export.reid_cnn import embedder_spec

log = logging.getLogger(__name__)

MODEL_NAME = "ocbp"


def build_torch_forward(names: list, in_dim: int, settings):
    """A torch module ``(parts, visibility, *weights) -> probability`` equal to ocbp.forward."""
    import torch
    from torch import nn

    d, heads, layers = settings.d_model, settings.heads, settings.layers
    pos = torch.tensor(ocbp.sinusoid_positions(NUM_PARTS + 1, d), dtype=torch.float32)

    class OCBPForward(nn.Module):
        def forward(self, parts, visibility, *weights):
            p = dict(zip(names, weights))
            b = parts.shape[0]
            t = NUM_PARTS + 1
            h = (parts * math.sqrt(in_dim)) @ p["w_in"] + p["b_in"]
            x = torch.cat([p["cls"].reshape(1, 1, d).expand(b, 1, d), h], dim=1) + pos
            allowed = torch.cat([torch.ones_like(visibility[:, :1], dtype=torch.bool), visibility > 0], 1)
            allowed = allowed[:, None, None, :]
            dh = d // heads
            for l in range(layers):
                q_ = f"l{l}."
                a = nn.functional.layer_norm(x, (d,), p[q_ + "ln1_g"], p[q_ + "ln1_b"], eps=ocbp.LN_EPS)
                q, k, v = ((a @ p[q_ + "w" + n] + p[q_ + "b" + n]).reshape(b, t, heads, dh).transpose(1, 2)
                           for n in "qkv")
                s = (q @ k.transpose(-1, -2)) * (1.0 / math.sqrt(dh))
                s = s.masked_fill(~allowed, float("-inf"))
                o = (torch.softmax(s, -1) @ v).transpose(1, 2).reshape(b, t, d)
                x = x + o @ p[q_ + "wo"] + p[q_ + "bo"]
                a2 = nn.functional.layer_norm(x, (d,), p[q_ + "ln2_g"], p[q_ + "ln2_b"], eps=ocbp.LN_EPS)
                x = x + torch.relu(a2 @ p[q_ + "w1"] + p[q_ + "b1"]) @ p[q_ + "w2"] + p[q_ + "b2"]
            c = nn.functional.layer_norm(x[:, 0], (d,), p["lnf_g"], p["lnf_b"], eps=ocbp.LN_EPS)
            logit = (torch.relu(c @ p["wh1"] + p["bh1"]) @ p["wh2"] + p["bh2"])[:, 0]
            return torch.sigmoid(logit)

    return OCBPForward().eval()


def export_ocbp(cfg, models_dir: Path, in_dim: int | None = None) -> list:
    """Write ``models/ocbp.{fp32,fp16}.onnx``; return their manifest entries (cached).

    ``in_dim`` (part embedding width) defaults to the feature-map channels of
    ``export.embedder_arch``: the parts are pooled from that map."""
    import onnx
    import onnxruntime as ort
    import torch

    models_dir = Path(models_dir)
    models_dir.mkdir(parents=True, exist_ok=True)
    if in_dim is None:
        in_dim = embedder_spec(cfg.export.embedder_arch)["feature_map_channels"]
    s = cfg.reid.model
    meta = {"d_model": s.d_model, "layers": s.layers, "heads": s.heads, "ffn_mult": s.ffn_mult,
            "head_hidden": s.head_hidden, "in_dim": in_dim, "parts": NUM_PARTS, "opset": cfg.export.opset}
    hit = cached_entries(models_dir, MODEL_NAME, None, meta)
    if hit is not None:
        log.info("%s: up to date, export skipped", MODEL_NAME)
        return hit

    rng = np.random.default_rng(s.seed)
    params = ocbp.init_params(in_dim, s, rng, np.float32)
    names = list(params)
    module = build_torch_forward(names, in_dim, s)
    feats = rng.normal(0, 1, (4, NUM_PARTS, in_dim)).astype(np.float32)
    feats /= np.linalg.norm(feats, axis=2, keepdims=True)
    vis = np.ones((4, NUM_PARTS), np.float32)
    vis[1, 3:] = 0.0
    feats[vis == 0] = 0.0
    args = (torch.from_numpy(feats), torch.from_numpy(vis)) + tuple(torch.from_numpy(params[n]) for n in names)
    buf = io.BytesIO()
    with torch.no_grad():
        torch.onnx.export(module, args, buf, dynamo=False, opset_version=cfg.export.opset,
                          input_names=["parts", "visibility"] + names, output_names=["probability"],
                          dynamic_axes={"parts": {0: "batch"}, "visibility": {0: "batch"},
                                        "probability": {0: "batch"}})
    fp32 = onnx.load_from_string(buf.getvalue())
    onnx.checker.check_model(fp32)
    fp16 = to_fp16_model(fp32)

    ref = ocbp.sigmoid(ocbp.forward(params, feats, vis, s.heads))
    feed = {"parts": feats, "visibility": vis, **params}
    out = {}
    for prec, m in (("fp32", fp32), ("fp16", fp16)):
        sess = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"])
        out[prec] = sess.run(["probability"], feed)[0]
    entries = []
    for prec, m in (("fp32", fp32), ("fp16", fp16)):
        file = f"{MODEL_NAME}.{prec}.onnx"
        onnx.save(m, str(models_dir / file))
        inputs, outputs = io_spec(m)
        entry = {"name": MODEL_NAME, "precision": prec, "file": file, "sha256": sha256_file(models_dir / file),
                 "source": None, "inputs": inputs, "outputs": outputs, "weights_as_inputs": names, **meta,
                 "numpy_parity": {"max_abs_probability_dev": float(np.abs(out[prec] - ref).max())}}
        if prec == "fp16":
            entry["fp16_parity"] = {"max_abs_probability_dev_vs_fp32": float(np.abs(out["fp16"] - out["fp32"]).max())}
        entries.append(entry)
    log.info("%s: exported (numpy parity %.2e)", MODEL_NAME, entries[0]["numpy_parity"]["max_abs_probability_dev"])
    return entries


if __name__ == "__main__":  # python -m export.ocbp_graph [models_dir]
    import sys

    from edge_app.config import load_config

    logging.basicConfig(level=logging.INFO)
    out_dir = Path(sys.argv[1] if len(sys.argv) > 1 else "models")
    e = export_ocbp(load_config(), out_dir)
    merge_manifest_entries(out_dir, e)
    print([(x["file"], x["numpy_parity"], x.get("fp16_parity")) for x in e])
