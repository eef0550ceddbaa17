"""Real images and video for checks and demos, from Debian and PyPI packages (cached)."""
from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from export.weights import cache_root, wheel_member

ULTRALYTICS_SPEC = "ultralytics==8.4.190"
VTEST_IN_DEB = "usr/share/doc/opencv-doc/examples/data/vtest.avi"


def ultralytics_image(name: str, cache_dir: str) -> np.ndarray:
    """``bus.jpg`` / ``zidane.jpg`` from the ultralytics wheel, as BGR."""
    import cv2

    path = cache_root(cache_dir) / "data" / name
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(wheel_member(ULTRALYTICS_SPEC, f"ultralytics/assets/{name}", cache_dir))
    img = cv2.imread(str(path))
    if img is None:
        path.unlink(missing_ok=True)
        raise RuntimeError(f"{path}: not a readable image (deleted; run again)")
    return img


def vtest_path(cache_dir: str, fetch: bool = True) -> Path | None:
    """``vtest.avi`` out of Debian's opencv-doc package (apt-get download + dpkg -x)."""
    target = cache_root(cache_dir) / "data" / "vtest.avi"
    if target.exists() and target.stat().st_size > 1_000_000:
        return target
    if not fetch:
        return None
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ok = subprocess.run(["apt-get", "download", "opencv-doc"], cwd=tmp, capture_output=True).returncode == 0
        if not ok:  # the package lists may be missing on a fresh machine
            subprocess.run(["apt-get", "update", "-qq"], capture_output=True)
            proc = subprocess.run(["apt-get", "download", "opencv-doc"], cwd=tmp, capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"apt-get download opencv-doc failed: {proc.stderr[-500:]}")
        deb = next(tmp.glob("opencv-doc_*.deb"))
        subprocess.run(["dpkg", "-x", str(deb), str(tmp / "x")], check=True)
        shutil.copyfile(tmp / "x" / VTEST_IN_DEB, target)
    return target


def video_frames(path: Path, indices: list) -> list:
    """Selected frames of a video, as (name, BGR)."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    out = []
    try:
        for i in indices:
            cap.set(cv2.CAP_PROP_POS_FRAMES, i)
            ok, img = cap.read()
            if ok:
                out.append((f"{path.name}#{i}", img))
    finally:
        cap.release()
    return out
