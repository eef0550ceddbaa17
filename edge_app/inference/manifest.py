"""``models/manifest.json``: what the export step produced, and the checks made before use."""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

MANIFEST_VERSION = 1
REBUILD_HINT = "rebuild with `edge-app export` (or `make models`)"


class ModelError(RuntimeError):
    """A model file is missing, corrupt, or does not match the manifest."""


@dataclass(frozen=True)
class ModelEntry:
    """One exported model as the manifest describes it."""

    name: str
    precision: str          # fp32 | fp16
    path: Path
    sha256: str
    inputs: list
    outputs: list
    meta: dict


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def manifest_path(models_dir: str | Path) -> Path:
    return Path(models_dir) / "manifest.json"


def load_manifest(models_dir: str | Path) -> dict:
    path = manifest_path(models_dir)
    if not path.exists():
        raise ModelError(f"{path}: no model manifest; {REBUILD_HINT}")
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ModelError(f"{path}: unreadable manifest ({e}); {REBUILD_HINT}") from None
    if not isinstance(data, dict) or data.get("manifest_version") != MANIFEST_VERSION:
        raise ModelError(f"{path}: manifest version {data.get('manifest_version') if isinstance(data, dict) else None!r}"
                         f" is not {MANIFEST_VERSION}; {REBUILD_HINT}")
    return data


def find_model(models_dir: str | Path, name: str, precision: str = "fp32",
               verify_sha256: bool = True, manifest: Optional[dict] = None) -> ModelEntry:
    """The manifest entry of ``name``/``precision``, with its file checked on disk."""
    manifest = manifest if manifest is not None else load_manifest(models_dir)
    mpath = manifest_path(models_dir)
    for m in manifest.get("models", []):
        if m.get("name") == name and m.get("precision") == precision:
            break
    else:
        have = sorted({f"{m.get('name')}/{m.get('precision')}" for m in manifest.get("models", [])})
        raise ModelError(f"{mpath}: no model {name}/{precision} (have: {', '.join(have) or 'none'}); "
                         f"{REBUILD_HINT}")
    path = Path(models_dir) / m["file"]
    if not path.exists():
        raise ModelError(f"{path}: model file missing; {REBUILD_HINT}")
    if verify_sha256:
        got = sha256_file(path)
        if got != m["sha256"]:
            raise ModelError(f"{path}: sha256 {got[:12]}... does not match the manifest's "
                             f"{m['sha256'][:12]}... (file changed or truncated); {REBUILD_HINT}")
    return ModelEntry(name=name, precision=precision, path=path, sha256=m["sha256"],
                      inputs=m.get("inputs", []), outputs=m.get("outputs", []), meta=m)


def write_manifest(models_dir: str | Path, manifest: dict) -> Path:
    path = manifest_path(models_dir)
    manifest = dict(manifest, manifest_version=MANIFEST_VERSION)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=False) + "\n")
    tmp.replace(path)  # atomic: a crash mid-export never leaves half a manifest
    return path
