"""ONNX Runtime session factory: provider preference, fallback, warm-up, report.

Which graph each provider runs (measured: FP16 ONNX is no faster on CPU, it only adds casts):
- TensorRT: the FP32 graph, with ``trt_fp16_enable`` (TensorRT picks FP16 kernels itself);
- CUDA: the FP16 graph (``keep_io_types``, so inputs and outputs stay float32);
- CPU: the FP32 graph.
A provider that fails to create the session or to run the warm-up is skipped and the next
one is tried; the providers the session really uses are logged and returned. A provider
that fails later, at run time (a GPU reset, a TensorRT engine gone bad), is left for the
next one by :class:`FallbackSession`, which reports it in ``SessionInfo.runtime_fallbacks``
and offers :meth:`FallbackSession.probe`: the runtime calls it in the background, with
back-off, to move back to the preferred provider once it works again.

``create_session`` takes an ``available`` provider list and a session ``factory`` (default:
the build's list and ``onnxruntime.InferenceSession``), so tests can stand in a GPU.
"""
from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from edge_app.inference.manifest import ModelError, find_model, load_manifest
from edge_app.inference.providers import INSTALL_HINT, ORT_NAMES, ProviderError
from edge_app.inference.settings import InferenceSettings

try:
    import onnxruntime as ort
except ImportError:   # the base package brings no ONNX Runtime: create_session says how to get one
    ort = None

log = logging.getLogger(__name__)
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
    restored: list = field(default_factory=list)  # [{from, to}] when a probe moved back

    def to_json(self) -> dict:
        return {"model": self.model, "precision": self.precision, "path": self.path,
                "providers": self.providers, "requested": self.requested,
                "skipped": self.skipped, "warmup_ms": round(self.warmup_ms, 2),
                "input_shapes": self.input_shapes, "runtime_fallbacks": self.runtime_fallbacks,
                "restored": self.restored}


def _require_ort():
    if ort is None:
        raise ProviderError(f"no ONNX Runtime is installed: {INSTALL_HINT}")
    return ort


def available_providers() -> list:
    """Our short names of the providers this onnxruntime build offers."""
    have = set(_require_ort().get_available_providers())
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


def zero_feed(session, dynamic: int = 1) -> dict:
    """Inputs of the right dtype with dynamic dimensions set to ``dynamic``."""
    feed = {}
    types = {"tensor(float)": np.float32, "tensor(float16)": np.float16,
             "tensor(int64)": np.int64, "tensor(int32)": np.int32, "tensor(bool)": np.bool_}
    for i in session.get_inputs():
        shape = [d if isinstance(d, int) and d > 0 else dynamic for d in i.shape]
        feed[i.name] = np.zeros(shape, dtype=types.get(i.type, np.float32))
    return feed


def with_threads(settings: InferenceSettings, threads: int) -> InferenceSettings:
    """``settings`` with a model's own CPU thread count (0 keeps ``intra_op_threads``)."""
    return replace(settings, intra_op_threads=threads) if threads else settings


def _open_on(kind: str, path: Path, settings: InferenceSettings, rt, factory: Callable,
             warmup: Optional[Callable]) -> tuple:
    """The session for ``path`` on provider ``kind`` (CPU behind it for the nodes it does not
    support), warmed up: ``(session, providers used, warm-up ms per run)``. Raises whatever
    fails, including a silent fall-back to another provider."""
    opts = rt.SessionOptions()
    if settings.intra_op_threads:
        opts.intra_op_num_threads = settings.intra_op_threads
    if not settings.allow_spinning:
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.add_session_config_entry("session.inter_op.allow_spinning", "0")
    opts.graph_optimization_level = rt.GraphOptimizationLevel.ORT_ENABLE_ALL
    providers = [_provider_options(kind, settings)]
    if kind != "cpu":
        providers.append(_provider_options("cpu", settings))  # for unsupported nodes only
    sess = factory(str(path), sess_options=opts, providers=providers)
    used = sess.get_providers()
    if ORT_NAMES[kind] not in used:
        raise RuntimeError(f"{ORT_NAMES[kind]} was requested but the session fell back to {used}")
    t0 = time.perf_counter()
    for _ in range(settings.warmup_runs):
        if warmup is not None:
            warmup(sess)
        else:
            sess.run(None, zero_feed(sess))
    return sess, used, (time.perf_counter() - t0) * 1000.0 / settings.warmup_runs


def create_session(models_dir: str | Path, name: str, settings: InferenceSettings,
                   warmup: Optional[Callable] = None, manifest: Optional[dict] = None,
                   available: Optional[list] = None, factory: Optional[Callable] = None,
                   precision_for: Optional[dict] = None) -> tuple:
    """The first provider in ``settings.providers`` that loads ``name`` and runs a warm-up.

    ``precision_for`` overrides :data:`PRECISION_FOR` per provider (the detector's INT8 graph
    on CPU: ``{"cpu": "int8"}``).

    Returns ``(session, SessionInfo, ModelEntry)``. Raises ModelError if the model is
    missing/mismatching, RuntimeError if no provider could run it. ``available`` (short
    names) and ``factory(path, sess_options=, providers=)`` replace the build's (tests).
    """
    manifest = manifest if manifest is not None else load_manifest(models_dir)
    rt = _require_ort()
    factory = factory or rt.InferenceSession
    have = available if available is not None else available_providers()
    skipped = {p: "not in this onnxruntime build" for p in settings.providers if p not in have}
    candidates = [p for p in settings.providers if p in have]
    if not candidates:
        raise RuntimeError(f"none of the configured providers {settings.providers} is available "
                           f"(this onnxruntime offers {have}); set inference.providers")
    errors = []
    for kind in candidates:
        precision = {**PRECISION_FOR, **(precision_for or {})}[kind]
        try:
            entry = find_model(models_dir, name, precision, settings.verify_sha256, manifest)
        except ModelError as e:
            if precision != "fp16":
                raise
            skipped[kind] = str(e)
            continue
        try:
            sess, used, warm_ms = _open_on(kind, entry.path, settings, rt, factory, warmup)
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
    caller skips that frame. :meth:`probe` tries the providers the session fell from and
    moves back when one works (``needs_probe`` says whether there is anything to retry);
    it holds no thread: the runtime calls it off the main loop. Every other attribute is
    the current session's.
    """

    def __init__(self, models_dir, name: str, settings: InferenceSettings, session, info: SessionInfo,
                 warmup: Optional[Callable] = None, manifest: Optional[dict] = None,
                 available: Optional[list] = None, factory: Optional[Callable] = None,
                 precision_for: Optional[dict] = None):
        self.models_dir, self.name, self.settings = models_dir, name, settings
        self.precision_for = precision_for
        self.warmup, self.manifest = warmup, manifest
        self.available, self.factory = available, factory
        self.session, self.info = session, info
        self._swap = threading.Lock()   # run()'s fallback and probe() may swap from two threads

    @classmethod
    def create(cls, models_dir, name: str, settings: InferenceSettings,
               warmup: Optional[Callable] = None, manifest: Optional[dict] = None,
               available: Optional[list] = None, factory: Optional[Callable] = None,
               precision_for: Optional[dict] = None) -> tuple:
        """Like :func:`create_session`: ``(FallbackSession, SessionInfo, ModelEntry)``."""
        sess, info, entry = create_session(models_dir, name, settings, warmup, manifest, available, factory,
                                           precision_for)
        return (cls(models_dir, name, settings, sess, info, warmup, manifest, available, factory, precision_for),
                info, entry)

    def _build(self, providers: list):
        return create_session(self.models_dir, self.name, replace(self.settings, providers=providers),
                              self.warmup, self.manifest, self.available, self.factory, self.precision_for)

    def run(self, output_names, feed, run_options=None):
        session, info = self.session, self.info
        try:
            return session.run(output_names, feed, run_options)
        except Exception as e:  # noqa: BLE001 - onnxruntime raises several kinds
            current = info.providers[0] if info.providers else None
            order = list(self.settings.providers)
            rest = order[order.index(current) + 1:] if current in order else []
            if not rest:
                raise
            log.error("%s: provider %s failed at run time (%s); moving to %s", self.name, current, e, rest)
            new, new_info, _ = self._build(rest)
            new_info.requested = list(info.requested)
            new_info.skipped = dict(info.skipped, **new_info.skipped)
            new_info.skipped[current] = f"failed at run time: {type(e).__name__}: {e}"
            new_info.runtime_fallbacks = info.runtime_fallbacks + [
                {"from": current, "to": new_info.providers[0] if new_info.providers else None,
                 "error": f"{type(e).__name__}: {e}"}]
            new_info.restored = list(info.restored)
            with self._swap:
                self.session, self.info = new, new_info
            return new.run(output_names, feed, run_options)

    def preferred_lost(self) -> list:
        """Configured providers ahead of the current one (those it fell from or skipped)."""
        current = self.info.providers[0] if self.info.providers else None
        order = list(self.settings.providers)
        return order[:order.index(current)] if current in order else []

    @property
    def needs_probe(self) -> bool:
        """True after a run-time fallback while a preferred provider is still not in use."""
        return bool(self.info.runtime_fallbacks) and bool(self.preferred_lost())

    def probe(self) -> bool:
        """Build the session on the preferred providers; on success swap it in (True).

        Blocking (a TensorRT engine may build): call it from a background thread.
        """
        wanted = self.preferred_lost()
        if not wanted:
            return False
        old = self.info
        try:
            new, info, _ = self._build(wanted)
        except Exception as e:  # noqa: BLE001 - still failing: the caller backs off
            log.info("%s: %s still unavailable (%s)", self.name, "+".join(wanted), e)
            return False
        info.requested = list(old.requested)
        info.runtime_fallbacks = list(old.runtime_fallbacks)
        info.restored = old.restored + [{"from": old.providers[0] if old.providers else None,
                                         "to": info.providers[0] if info.providers else None}]
        with self._swap:
            self.session, self.info = new, info
        log.warning("%s: provider %s works again: moved back from %s", self.name,
                    "+".join(info.providers), "+".join(old.providers))
        return True

    def __getattr__(self, attr):
        return getattr(self.session, attr)
