"""ONNX Runtime session factory: provider preference, fallback, warm-up, report.

Which graph each provider runs (measured: FP16 ONNX is no faster on CPU, it only adds casts):
- TensorRT: the FP32 graph, with ``trt_fp16_enable`` (TensorRT picks FP16 kernels itself);
- CUDA: the FP16 graph (``keep_io_types``, so inputs and outputs stay float32);
- CPU: the FP32 graph.
A provider that fails to create the session or to run the warm-up is skipped and the next
one is tried; the providers the session really uses are logged and returned. A provider
that fails later, at run time (a GPU reset, a TensorRT engine gone bad), is left for the
next one by :class:`FallbackSession`, which reports it in ``SessionInfo.runtime_fallbacks``.
"""
from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import onnxruntime as ort

from edge_app.inference.manifest import ModelError, find_model, load_manifest
from edge_app.inference.settings import InferenceSettings

log = logging.getLogger(__name__)

ORT_NAMES = {"tensorrt": "TensorrtExecutionProvider", "cuda": "CUDAExecutionProvider",
             "cpu": "CPUExecutionProvider"}
PRECISION_FOR = {"tensorrt": "fp32", "cuda": "fp16", "cpu": "fp32"}


@dataclass
class SessionInfo:
    """What a session turned out to be; goes into timing.json and the profile report."""

    model: str
    precision: str
    path: str
    providers: list
    requested: list
    skipped: dict = field(default_factory=dict)   # provider -> why it was not used
    warmup_ms: float = 0.0
    input_shapes: dict = field(default_factory=dict)
    runtime_fallbacks: list = field(default_factory=list)  # [{from, to, error}] after a run failed

    def to_json(self) -> dict:
        return {"model": self.model, "precision": self.precision, "path": self.path,
                "providers": self.providers, "requested": self.requested,
                "skipped": self.skipped, "warmup_ms": round(self.warmup_ms, 2),
                "input_shapes": self.input_shapes, "runtime_fallbacks": self.runtime_fallbacks}


def available_providers() -> list:
    """Our short names of the providers this onnxruntime build offers."""
    have = set(ort.get_available_providers())
    return [k for k, v in ORT_NAMES.items() if v in have]


def _provider_options(kind: str, settings: InferenceSettings) -> tuple:
    if kind == "tensorrt":
        cache = Path(os.path.expanduser(settings.cache_dir))
        cache.mkdir(parents=True, exist_ok=True)
        return (ORT_NAMES[kind], {
            "trt_fp16_enable": bool(settings.trt_fp16),
            "trt_engine_cache_enable": True,
            "trt_engine_cache_path": str(cache),
            "trt_timing_cache_enable": True,
            "trt_timing_cache_path": str(cache),
            "trt_max_workspace_size": int(settings.trt_workspace_mb) << 20,
        })
    if kind == "cuda":
        return (ORT_NAMES[kind], {})
    return (ORT_NAMES[kind], {})


def zero_feed(session: ort.InferenceSession, dynamic: int = 1) -> dict:
    """Inputs of the right dtype with dynamic dimensions set to ``dynamic``."""
    feed = {}
    types = {"tensor(float)": np.float32, "tensor(float16)": np.float16,
             "tensor(int64)": np.int64, "tensor(int32)": np.int32, "tensor(bool)": np.bool_}
    for i in session.get_inputs():
        shape = [d if isinstance(d, int) and d > 0 else dynamic for d in i.shape]
        feed[i.name] = np.zeros(shape, dtype=types.get(i.type, np.float32))
    return feed


def create_session(models_dir: str | Path, name: str, settings: InferenceSettings,
                   warmup: Optional[Callable[[ort.InferenceSession], None]] = None,
                   manifest: Optional[dict] = None) -> tuple:
    """The first provider in ``settings.providers`` that loads ``name`` and runs a warm-up.

    Returns ``(session, SessionInfo, ModelEntry)``. Raises ModelError if the model is
    missing/mismatching, RuntimeError if no provider could run it.
    """
    manifest = manifest if manifest is not None else load_manifest(models_dir)
    have = available_providers()
    skipped = {p: "not in this onnxruntime build" for p in settings.providers if p not in have}
    candidates = [p for p in settings.providers if p in have]
    if not candidates:
        raise RuntimeError(f"none of the configured providers {settings.providers} is available "
                           f"(this onnxruntime offers {have}); set inference.providers")
    errors = []
    for kind in candidates:
        precision = PRECISION_FOR[kind]
        try:
            entry = find_model(models_dir, name, precision, settings.verify_sha256, manifest)
        except ModelError as e:
            if precision == "fp32":
                raise
            skipped[kind] = str(e)
            continue
        opts = ort.SessionOptions()
        if settings.intra_op_threads:
            opts.intra_op_num_threads = settings.intra_op_threads
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        providers = [_provider_options(kind, settings)]
        if kind != "cpu":
            providers.append(_provider_options("cpu", settings))  # for unsupported nodes only
        try:
            sess = ort.InferenceSession(str(entry.path), sess_options=opts, providers=providers)
            used = sess.get_providers()
            if ORT_NAMES[kind] not in used:
                raise RuntimeError(f"{ORT_NAMES[kind]} was requested but the session fell back to {used}")
            t0 = time.perf_counter()
            for _ in range(settings.warmup_runs):
                if warmup is not None:
                    warmup(sess)
                else:
                    sess.run(None, zero_feed(sess))
            warm_ms = (time.perf_counter() - t0) * 1000.0 / settings.warmup_runs
        except ModelError:
            raise
        except Exception as e:  # noqa: BLE001 - any provider failure means "try the next one"
            if "INVALID_PROTOBUF" in str(e) or "Protobuf parsing failed" in str(e):
                raise ModelError(f"{entry.path}: not a valid ONNX file ({e}); rebuild with "
                                 "`edge-app export`") from None
            skipped[kind] = f"{type(e).__name__}: {e}"
            errors.append(f"{kind}: {e}")
            log.warning("%s: provider %s failed (%s); trying the next one", name, kind, e)
            continue
        short = [k for k, v in ORT_NAMES.items() if v in used]
        info = SessionInfo(model=name, precision=precision, path=str(entry.path),
                           providers=short, requested=list(settings.providers), skipped=skipped,
                           warmup_ms=warm_ms,
                           input_shapes={i.name: list(i.shape) for i in sess.get_inputs()})
        log.info("%s: %s on %s (warm-up %.1f ms)", name, precision, "+".join(short), warm_ms)
        return sess, info, entry
    raise RuntimeError(f"{name}: no provider could run the model: " + "; ".join(errors))


class FallbackSession:
    """An onnxruntime session that survives its provider failing at run time.

    ``run`` that raises on the current provider rebuilds the session (with warm-up) on the
    configured providers after it, reports the move in ``info.runtime_fallbacks`` (and the
    log), and runs the call again there. On the last provider the error is raised: the
    caller skips that frame. Every other attribute is the current session's.
    """

    def __init__(self, models_dir, name: str, settings: InferenceSettings, session, info: SessionInfo,
                 warmup: Optional[Callable] = None, manifest: Optional[dict] = None):
        self.models_dir, self.name, self.settings = models_dir, name, settings
        self.warmup, self.manifest = warmup, manifest
        self.session, self.info = session, info

    @classmethod
    def create(cls, models_dir, name: str, settings: InferenceSettings,
               warmup: Optional[Callable] = None, manifest: Optional[dict] = None) -> tuple:
        """Like :func:`create_session`: ``(FallbackSession, SessionInfo, ModelEntry)``."""
        sess, info, entry = create_session(models_dir, name, settings, warmup, manifest)
        return cls(models_dir, name, settings, sess, info, warmup, manifest), info, entry

    def run(self, output_names, feed, run_options=None):
        try:
            return self.session.run(output_names, feed, run_options)
        except Exception as e:  # noqa: BLE001 - onnxruntime raises several kinds
            current = self.info.providers[0] if self.info.providers else None
            order = list(self.settings.providers)
            rest = order[order.index(current) + 1:] if current in order else []
            if not rest:
                raise
            log.error("%s: provider %s failed at run time (%s); moving to %s", self.name, current, e, rest)
            session, info, _ = create_session(self.models_dir, self.name,
                                              replace(self.settings, providers=rest), self.warmup,
                                              self.manifest)
            info.requested = list(self.info.requested)
            info.skipped = dict(self.info.skipped, **info.skipped)
            info.skipped[current] = f"failed at run time: {type(e).__name__}: {e}"
            info.runtime_fallbacks = self.info.runtime_fallbacks + [
                {"from": current, "to": info.providers[0] if info.providers else None,
                 "error": f"{type(e).__name__}: {e}"}]
            self.session, self.info = session, info
            return self.session.run(output_names, feed, run_options)

    def __getattr__(self, attr):
        return getattr(self.session, attr)
