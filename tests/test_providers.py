"""Required providers fail the start (or warn loudly); after a run-time fallback the preferred
provider is probed again in the background, with back-off, and restored when it works.

The GPU is a stand-in: a provider list that offers "cuda" and a session factory whose
"cuda" sessions are real CPU onnxruntime sessions that can be switched off like a GPU."""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from edge_app.inference.providers import OrtBuild, ProviderError, check_build
from edge_app.inference.session import FallbackSession, zero_feed
from edge_app.runtime.provider_probe import ProviderProbe, check_at_start, check_sessions

ort = pytest.importorskip("onnxruntime")


def _inf(cfg, **kw):
    return replace(cfg.inference, **kw)


def test_required_provider_missing_from_the_build_fails_the_start(cfg):
    cpu_only = OrtBuild({"onnxruntime": "1.23.2"}, "1.23.2", ["cpu"], ["CPUExecutionProvider"])
    inf = _inf(cfg, require_providers=["tensorrt"])
    with pytest.raises(ProviderError) as e:
        check_at_start(inf, cpu_only)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith("inference.require_providers: tensorrt required but this ONNX Runtime "
                          "(onnxruntime) offers cpu; install a GPU build")
    assert "on_missing_provider: warn" in msg


def test_warn_mode_goes_on_with_a_warning_for_the_status_line(cfg, caplog):
    cpu_only = OrtBuild({"onnxruntime": "1.23.2"}, "1.23.2", ["cpu"], ["CPUExecutionProvider"])
    inf = _inf(cfg, require_providers=["tensorrt"], on_missing_provider="warn")
    warnings = check_at_start(inf, cpu_only)
    assert warnings == ["inference.require_providers: tensorrt required but this ONNX Runtime "
                        "(onnxruntime) offers cpu"]
    assert any(r.levelname == "ERROR" and "running anyway" in r.getMessage() for r in caplog.records)


def test_a_gpu_build_with_the_required_provider_passes(cfg):
    gpu = OrtBuild({"onnxruntime-gpu": "1.23.2"}, "1.23.2", ["tensorrt", "cuda", "cpu"], [])
    assert check_at_start(_inf(cfg, require_providers=["tensorrt"]), gpu) == []
    assert gpu.describe() == "ONNX Runtime 1.23.2 (onnxruntime-gpu 1.23.2): providers tensorrt, cuda, cpu"


def test_no_onnxruntime_and_two_distributions():
    with pytest.raises(ProviderError, match=r"no ONNX Runtime is installed: install one ONNX Runtime: "
                                            r"pip install 'edge-app\[cpu\]'"):
        check_build(OrtBuild({}, None, [], []))
    both = OrtBuild({"onnxruntime": "1.23.2", "onnxruntime-gpu": "1.23.2"}, "1.23.2", ["cpu"], [])
    assert check_build(both) == ["several ONNX Runtime distributions share one module (onnxruntime, "
                                 "onnxruntime-gpu): the last one installed wins; uninstall all but one"]


def test_a_session_that_landed_on_cpu_counts_as_missing(cfg):
    from edge_app.inference.session import SessionInfo

    infos = [SessionInfo("yolo11n-pose", "fp32", "x", ["cpu"], ["tensorrt", "cpu"])]
    with pytest.raises(ProviderError, match="tensorrt required but yolo11n-pose runs on cpu"):
        check_sessions(_inf(cfg, require_providers=["tensorrt"]), infos)
    infos[0].providers = ["tensorrt", "cpu"]
    assert check_sessions(_inf(cfg, require_providers=["tensorrt"]), infos) == []


def test_the_real_build_is_reported(cfg):
    from edge_app.inference.providers import onnxruntime_build

    b = onnxruntime_build()
    assert b.version == ort.__version__ and "cpu" in b.providers
    assert b.describe().startswith(f"ONNX Runtime {ort.__version__} (")


# ---------------------------------------------------------------- probe and restore

class FakeGpu:
    """'cuda' sessions are CPU sessions that report CUDA, and fail while ``down``."""

    def __init__(self):
        self.down = False
        self.builds = []

    def factory(self, path, sess_options=None, providers=None):
        kind = providers[0][0]
        self.builds.append(kind)
        real = ort.InferenceSession(path, sess_options=sess_options, providers=["CPUExecutionProvider"])
        if kind == "CPUExecutionProvider":
            return real
        if self.down:
            raise RuntimeError("CUDA error: no CUDA-capable device is detected (fake)")
        return _GpuSession(real, self)


class _GpuSession:
    def __init__(self, real, gpu):
        self.real, self.gpu = real, gpu

    def get_providers(self):
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]

    def get_inputs(self):
        return self.real.get_inputs()

    def run(self, names, feed, run_options=None):
        if self.gpu.down:
            raise RuntimeError("CUDA error: an illegal memory access was encountered (fake)")
        return self.real.run(names, feed, run_options)


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _session(models_dir, cfg, gpu):
    inf = _inf(cfg, providers=["cuda", "cpu"])
    fs, info, _ = FallbackSession.create(models_dir, "reid-mobilenetv2", inf,
                                         available=["cuda", "cpu"], factory=gpu.factory)
    return fs, inf


def _cosine(a, b):
    a, b = a.ravel(), b.ravel()
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))


def test_probe_with_backoff_restores_the_preferred_provider(models_dir, cfg):
    gpu = FakeGpu()
    fs, inf = _session(models_dir, cfg, gpu)
    assert fs.info.providers == ["cuda", "cpu"] and fs.info.precision == "fp16" and not fs.needs_probe
    rng = np.random.default_rng(0)
    feed = {k: rng.random(v.shape, np.float32) for k, v in zero_feed(fs.session, dynamic=2).items()}
    ref = fs.run(None, feed)[0]

    gpu.down = True
    got = fs.run(None, feed)[0]                              # answered on cpu
    assert fs.info.providers == ["cpu"] and fs.needs_probe
    assert _cosine(got, ref) > 0.99                          # FP32 on cpu, FP16 on the "GPU"

    clock = Clock()
    probe = ProviderProbe(lambda: [fs], initial_s=30, max_s=100, clock=clock)
    tries = []
    for t in range(0, 400):
        clock.t = float(t)
        for name, ok in probe.step():
            tries.append((t, ok))
        if t == 150:
            gpu.down = False                                 # the GPU is back
    # first try 30 s after the fallback was seen, then waits of 60, 100 (capped), 100 ...
    assert tries == [(30, False), (90, False), (190, True)]
    assert fs.info.providers == ["cuda", "cpu"] and not fs.needs_probe
    assert fs.info.restored == [{"from": "cpu", "to": "cuda"}]
    assert [f["from"] for f in fs.info.runtime_fallbacks] == ["cuda"]      # the history stays
    assert np.allclose(fs.run(None, feed)[0], ref, atol=1e-6)
    assert probe.stats() == {"probes": 3, "restored": 1, "pending": 0}


def test_probe_thread_restores_off_the_caller(models_dir, cfg):
    gpu = FakeGpu()
    fs, _ = _session(models_dir, cfg, gpu)
    feed = zero_feed(fs.session, dynamic=1)
    gpu.down = True
    fs.run(None, feed)
    assert fs.info.providers == ["cpu"]
    gpu.down = False
    probe = ProviderProbe(lambda: [fs], initial_s=0.01, max_s=0.05).start()
    try:
        end = time.monotonic() + 20
        # the probe thread swaps the session before it counts the restore: wait for both
        while (fs.info.providers[0] != "cuda" or probe.restored == 0) and time.monotonic() < end:
            fs.run(None, feed)                               # the caller keeps running meanwhile
            time.sleep(0.01)
        assert fs.info.providers[0] == "cuda" and probe.restored == 1
    finally:
        assert probe.close(5.0)


def test_no_probe_without_a_run_time_fallback_or_when_disabled(models_dir, cfg):
    gpu = FakeGpu()
    gpu.down = True                                           # cuda failed at start: not a fallback
    fs, _ = _session(models_dir, cfg, gpu)
    assert fs.info.providers == ["cpu"] and not fs.needs_probe
    assert not ProviderProbe(lambda: [fs], initial_s=0, max_s=1).enabled
