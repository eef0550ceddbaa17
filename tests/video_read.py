"""Reading a written video back in tests (the outputs' and the demo-rate tests')."""
from __future__ import annotations

import cv2


def read_video(path) -> tuple[list, str]:
    """Every frame OpenCV decodes from ``path``, and the container's fourcc."""
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode(errors="replace")
    cap.release()
    return frames, fourcc
