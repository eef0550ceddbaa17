"""The export step: every model -> ONNX FP32 + FP16 and ``models/manifest.json``.

Idempotent: a model whose manifest entries still match (same weights sha256, same export
settings, files on disk with the recorded sha256) is not exported again.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

from edge_app.config import Config
from edge_app.inference.manifest import ModelError, find_model, load_manifest, write_manifest

log = logging.getLogger(__name__)


def _fingerprint_detector(cfg: Config) -> dict:
    return {"sha256": cfg.export.detector_sha256, "imgsz": cfg.detector.imgsz, "opset": cfg.export.opset}


def _up_to_date(models_dir: Path, manifest: dict | None, name: str, want: dict) -> bool:
    if not manifest:
        return False
    try:
        for precision in ("fp32", "fp16"):
            entry = find_model(models_dir, name, precision, verify_sha256=True, manifest=manifest)
            got = {"sha256": (entry.meta.get("source") or {}).get("sha256"),
                   "imgsz": entry.meta.get("imgsz"), "opset": entry.meta.get("opset")}
            if any(got[k] != v for k, v in want.items() if k in got):
                return False
    except ModelError:
        return False
    return True


def run_export(cfg: Config, force: bool = False, only: list | None = None) -> dict:
    """Export what is missing or stale; returns the written manifest."""
    from export.data import ultralytics_image, video_frames, vtest_path

    models_dir = Path(cfg.export.models_dir)
    models_dir.mkdir(parents=True, exist_ok=True)
    try:
        manifest = load_manifest(models_dir)
    except ModelError:
        manifest = {"models": []}
    entries = {(m["name"], m["precision"]): m for m in manifest.get("models", [])}
    wanted = only or ["detector", "embedder", "ocbp"]
    report = {}

    def replace(new_entries):
        for e in new_entries:
            entries[(e["name"], e["precision"])] = e
        write_manifest(models_dir, {"models": list(entries.values()), "written": time.strftime("%Y-%m-%dT%H:%M:%S")})

    if "detector" in wanted:
        if not force and _up_to_date(models_dir, manifest, cfg.detector.model, _fingerprint_detector(cfg)):
            report["detector"] = "up to date"
        else:
            t0 = time.time()
            images = [("bus.jpg", ultralytics_image("bus.jpg", cfg.export.cache_dir)),
                      ("zidane.jpg", ultralytics_image("zidane.jpg", cfg.export.cache_dir))]
            vt = vtest_path(cfg.export.cache_dir)
            if vt is not None:
                images += video_frames(vt, [0, 200, 400, 600])
            from export.detector import build_detector

            replace(build_detector(cfg, models_dir, images))
            report["detector"] = f"exported in {time.time() - t0:.1f} s"
    if "embedder" in wanted:
        from export.reid_cnn import export_reid_cnn

        t0 = time.time()
        replace(export_reid_cnn(cfg, models_dir))
        report["embedder"] = f"checked/exported in {time.time() - t0:.1f} s"
    if "ocbp" in wanted:
        from export.ocbp_graph import export_ocbp

        t0 = time.time()
        replace(export_ocbp(cfg, models_dir))
        report["ocbp"] = f"checked/exported in {time.time() - t0:.1f} s"
    final = load_manifest(models_dir)
    final["report"] = report
    return final
