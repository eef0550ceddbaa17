"""Outputs of a run, each behind a bounded queue and its own thread (never stalls the loop).

``open_outputs`` builds the configured combination: frames.jsonl, results MCAP (JSON or
ROS 2 encoding, optional thumbnails), a ZeroMQ PUB stream, the annotated video and the
raw-frame recording.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

from edge_app.runtime.outputs.base import ThreadedOutput

log = logging.getLogger(__name__)

__all__ = ["ThreadedOutput", "open_outputs", "close_outputs"]


def _open_file_outputs(settings, out: Path, fps: float, save_video: bool, metadata: Optional[dict],
                       t_base_camera, opened: list) -> None:
    """The outputs that write files in ``out`` (appended to ``opened`` one by one, so a later
    failure closes the earlier ones)."""
    q = settings.queue_size
    out.mkdir(parents=True, exist_ok=True)
    if settings.jsonl:
        from edge_app.runtime.outputs.jsonl import JsonlOutput

        opened.append(JsonlOutput(out / "frames.jsonl", q, settings.flush_every_s,
                                  int(settings.jsonl_max_mb * 1024 * 1024)))
    if settings.mcap:
        from edge_app.runtime.outputs.mcap_results import McapResults

        opened.append(McapResults(out / "results.mcap", settings.mcap_ros2,
                                  settings.mcap_thumbnails, settings.thumbnail_width,
                                  settings.thumbnail_jpeg_quality, settings.mcap_chunk_kb, q,
                                  metadata, settings.flush_every_s,
                                  int(settings.mcap_max_mb * 1024 * 1024), settings.mcap_retry_s,
                                  settings.ros2, t_base_camera))
    if save_video or settings.save_video:
        from edge_app.runtime.outputs.video import VideoOutput, video_path

        opened.append(VideoOutput(video_path(out, settings.video_codec), settings.video_fps or fps,
                                  settings.video_codec, q, settings.video_scale))


def open_outputs(settings, out_dir: Optional[str], fps: float, save_video: bool = False,
                 record_path: Optional[str] = None, metadata: Optional[dict] = None,
                 runtime=None, t_base_camera=None, foxglove_port: Optional[int] = None) -> list:
    """The outputs ``settings`` (OutputSettings) asks for; file outputs go in ``out_dir``
    (None = no files: profile). ``runtime`` (RuntimeSettings): the CURVE keys and ipc
    socket mode/group of the ZeroMQ PUB. ``t_base_camera``: the camera mount (4x4) for
    /tf_static and Foxglove's transforms; ``foxglove_port`` (not None) starts the Foxglove
    WebSocket server there (-1 = ``outputs.foxglove.port``, 0 = any free port). Closes the
    ones already open if a later one fails."""
    opened: list = []
    try:
        q = settings.queue_size
        if out_dir:
            _open_file_outputs(settings, Path(out_dir), fps, save_video, metadata, t_base_camera, opened)
        if settings.zmq:
            from edge_app.runtime.outputs.zmq_pub import ZmqPublisher

            net = {} if runtime is None else dict(auth=runtime.zmq_auth, ipc_group=runtime.ipc_socket_group,
                                                  ipc_mode=int(runtime.ipc_socket_mode, 8))
            opened.append(ZmqPublisher(settings.zmq_endpoint, settings.zmq_topic, settings.zmq_hwm, q, **net))
        if settings.dds.enabled:
            from edge_app.runtime.outputs.dds import DdsPublisher

            opened.append(DdsPublisher(settings.dds, settings.ros2, t_base_camera, q))
        if foxglove_port is None and settings.foxglove.enabled:
            foxglove_port = -1
        if foxglove_port is not None:
            from edge_app.runtime.outputs.foxglove_live import FoxgloveLive

            opened.append(FoxgloveLive(settings.foxglove, settings.ros2, t_base_camera,
                                       settings.foxglove.port if foxglove_port < 0 else foxglove_port, q))
        if record_path:
            from edge_app.runtime.outputs.raw_recording import RawFrameRecording

            opened.append(RawFrameRecording(record_path, q, settings.flush_every_s, settings.mcap_retry_s))
    except Exception:
        close_outputs(opened, 2.0)
        raise
    if runtime is not None and runtime.background_nice:
        for o in opened:
            o.renice(runtime.background_nice)
    return opened


def close_outputs(outputs: list, timeout: float) -> dict:
    """Close every output (each gets ``timeout``); returns their final stats by name. An output
    that dropped frames (its queue was full) says so in the log, naming its file."""
    stats = {}
    for o in outputs:
        ok = o.close(timeout)
        s = o.stats()
        s["closed_cleanly"] = ok
        s["unwritten"] = 0 if ok else s.get("lag", 0)   # still queued when closing gave up
        stats[o.name] = s
        where = getattr(o, "path", None)
        name = f"{o.name} ({where})" if where else o.name
        if s.get("dropped"):
            log.warning("%s: %d of %d frames dropped (its queue was full: the writer fell behind)",
                        name, s["dropped"], s["dropped"] + s.get("written", 0) + s["unwritten"])
    return stats
