"""Settings of the ONNX Runtime sessions, the pose detector and the re-ID embedder."""
from __future__ import annotations

from dataclasses import dataclass

from edge_app.params import ConfigError, param, section

PROVIDERS = ["tensorrt", "cuda", "cpu"]


@dataclass
class InferenceSettings:
    providers: list[str] = param(["tensorrt", "cuda", "cpu"],
                                 "provider preference; those the installed onnxruntime lacks are skipped")
    cache_dir: str = param("~/.cache/edge_app/trt", "TensorRT engine and timing cache folder")
    trt_fp16: bool = param(True, "TensorRT builds FP16 engines from the FP32 graph (trt_fp16_enable)")
    trt_workspace_mb: int = param(1024, "TensorRT builder workspace", min=64)
    intra_op_threads: int = param(2, "CPU threads per session (0 = onnxruntime's default)", min=0)
    allow_spinning: bool = param(True, "CPU sessions' pool threads spin-wait for work after each op "
                                 "(session.intra_op.allow_spinning): lower latency on an idle CPU, but "
                                 "the spinning takes cores that other threads (video encoder, re-ID "
                                 "workers) need on a small CPU", source="onnxruntime default")
    warmup_runs: int = param(1, "inferences run at session creation to prove it works", min=1)
    verify_sha256: bool = param(True, "check each model file's sha256 against models/manifest.json")
    require_providers: list[str] = param([], "providers that must run the models, e.g. [tensorrt] on a "
                                         "Jetson: without them the start fails (or warns, see "
                                         "on_missing_provider) instead of running at CPU speed")
    on_missing_provider: str = param("fail", "a required provider is missing: 'fail' the start (exit "
                                     "78), or 'warn' in the log and the systemd STATUS= and go on",
                                     choices=["fail", "warn"])
    reprobe_initial_s: float = param(30.0, "after a run-time fallback, first retry of the preferred "
                                     "provider (in the background; 0 = never retry)", min=0.0,
                                     source="ours")
    reprobe_max_s: float = param(600.0, "retry interval cap; the interval doubles after each failed "
                                 "retry", min=1.0, source="ours")

    def validate(self):
        for p in list(self.providers) + list(self.require_providers):
            if p not in PROVIDERS:
                raise ConfigError(f"providers: {p!r} is not one of {PROVIDERS}")
        missing = [p for p in self.require_providers if p not in self.providers]
        if missing:
            raise ConfigError(f"require_providers: {missing} are not in inference.providers "
                              f"{self.providers}")
        if not self.providers:
            raise ConfigError("providers: at least one provider is needed")


@dataclass
class BandSettings:
    """A second detector pass over the horizontal band of the frame where far (small) people
    stand, at a larger scale than the full-frame pass; both passes are merged by NMS."""

    enabled: bool = param(False, "run the second pass")
    top: float = param(0.0, "band top edge, fraction of the frame height", min=0.0, max=1.0)
    bottom: float = param(0.5, "band bottom edge, fraction of the frame height", min=0.0, max=1.0)
    width: int = param(960, "band graph input width (the band is letterboxed into width x height; "
                       "multiple of 32)", min=64, max=4096)
    height: int = param(320, "band graph input height (multiple of 32)", min=64, max=4096)
    margin_px: int = param(16, "letterbox padding kept on every side of the band's rows inside its graph "
                           "(input px): rows filling the graph to its border, or the frame's width filling "
                           "it, lowered the band's person scores throughout (README 'Detector settings')",
                           min=0, source="ours (half a stride-32 cell)")
    merge_iou: float = param(0.5, "IoU above which a band detection and a full-frame one are the same "
                             "person (OpenCV NMS over both passes)", min=0.0, max=1.0, source="ours")
    edge_px: float = param(3.0, "band boxes within this many pixels of a band edge inside the frame are "
                           "cut people and are dropped (the full-frame pass sees them whole)", min=0.0,
                           source="ours")
    placement: str = param("fixed", "fixed: the band is top..bottom; auto: placed from the full-frame "
                           "pass's own people (a ground-plane fit of box height against foot row over "
                           "the first frames, see README 'Detector settings'), off until then and "
                           "off where the full pass finds everyone large", choices=["fixed", "auto"])
    auto_warmup_frames: int = param(25, "auto: frames of the full pass alone before the band is first "
                                    "placed (5 s at 5 Hz)", min=1, source="ours")
    auto_update_every: int = param(25, "auto: frames between re-placements", min=1, source="ours")
    auto_samples: int = param(400, "auto: latest full-pass people kept for the fit", min=10, source="ours")
    auto_min_people: int = param(15, "auto: fewer confident people than this kept: no band", min=3,
                                 source="ours")
    auto_min_score: float = param(0.5, "auto: full-pass people at or above this score enter the fit",
                                  min=0.0, max=1.0, source="ours")
    auto_floor_quantile: float = param(0.25, "auto: the full pass's floor is this quantile of the "
                                       "heights it finds; the band ends at the foot row where the fit "
                                       "gives that height (below it the full pass finds people)",
                                       min=0.0, max=1.0, source="ours")
    auto_small_px: float = param(150.0, "auto: a band only when that floor is below this many full-pass "
                                 "input pixels (people the network sees as small or medium)",
                                 min=1.0, source="COCO large-object area 96^2 px at the pedestrian "
                                 "aspect 0.41 (Caltech Pedestrians)")
    auto_min_px: float = param(32.0, "auto: the band reaches up to the head of the farthest person "
                               "this many band-input pixels tall", min=1.0,
                               source="COCO small-object side, 32 px")
    auto_hysteresis: float = param(0.05, "auto: a re-placement moves the band only when an edge moves "
                                   "more than this fraction of the frame height", min=0.0, max=1.0,
                                   source="ours")

    def validate(self):
        for key in ("width", "height"):
            if getattr(self, key) % 32:
                raise ConfigError(f"{key}: {getattr(self, key)} is not a multiple of 32")
        if self.bottom <= self.top:
            raise ConfigError(f"bottom: {self.bottom} must be below top {self.top}")


@dataclass
class DetectorSettings:
    model: str = param("yolo11n-pose", "model name in models/manifest.json")
    imgsz: int = param(640, "letterbox input size (square, multiple of 32)", min=128, max=2048,
                       source="Ultralytics default")
    conf_threshold: float = param(0.25, "minimum person score", min=0.0, max=1.0, source="Ultralytics default")
    iou_threshold: float = param(0.7, "NMS IoU", min=0.0, max=1.0, source="Ultralytics default")
    max_detections: int = param(300, "upper bound of persons per frame after NMS", min=1)
    min_box_px: float = param(2.0, "boxes thinner than this are dropped", min=0.0)
    intra_op_threads: int = param(0, "CPU threads of the detector's sessions (0 = "
                                  "inference.intra_op_threads)", min=0)
    cpu_precision: str = param("fp32", "graph the CPU provider runs: fp32, or int8 (static QDQ "
                               "quantization made by the export step; see README 'Detector settings')",
                               choices=["fp32", "int8"])
    band: BandSettings = section(BandSettings, "second pass over the band where far people stand")

    def validate(self):
        if self.imgsz % 32:
            raise ConfigError(f"imgsz: {self.imgsz} is not a multiple of 32")


@dataclass
class EmbedderSettings:
    enabled: bool = param(True, "compute appearance descriptors (needed by 'appearance', groups, re-ID)")
    model: str = param("reid-mobilenetv2", "model name in models/manifest.json")
    input_height: int = param(256, "crop height fed to the CNN", min=32)
    input_width: int = param(128, "crop width fed to the CNN", min=16)
    max_batch: int = param(32, "crops per inference call", min=1)
    intra_op_threads: int = param(0, "CPU threads of the embedder's session (0 = inference.intra_op_threads)",
                                  min=0)
    min_crop_px: int = param(2, "a box whose clipped crop is thinner than this gets NaN descriptors", min=1)
