"""Settings of the main loop, the workers, the service and the outputs."""
from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from typing import ClassVar, Union
from urllib.parse import urlsplit

from edge_app.config_renames import replaced
from edge_app.params import ConfigError, param, section
from edge_app.robot.settings import DdsSettings, FoxgloveSettings, Ros2Settings


@dataclass
class PoseInputSettings:
    source: str = param("frame", "robot pose for the target's map position: 'frame' = the pose "
                        "recorded with each frame (identity when none), 'zmq' = a ZeroMQ topic, "
                        "'none' = identity (map = robot frame)", choices=["frame", "zmq", "none"])
    zmq_endpoint: str = param("tcp://127.0.0.1:5562", "SUB endpoint of the pose publisher (connect)")
    zmq_topic: str = param("pose", "topic of the pose messages ('<topic> <json>')")
    max_age_s: float = param(0.5, "a pose whose stamp is older than this relative to the frame's "
                             "capture time (or none) is not used: xyz_map null, pose_stale true",
                             min=0.0)
    require_stamp: bool = param(True, "zmq: a pose message must carry its own 'stamp' (Unix time, s; "
                                "or ROS header.stamp {sec, nanosec}); false = arrival time is its stamp")
    max_message_bytes: int = param(65536, "zmq: larger pose messages are refused (counted)", min=64)


@dataclass
class ZmqAuthSettings:
    server_secret_key: str = param("", "CURVE secret key file (zmq.auth .key_secret) of the bound "
                                   "sockets (control, results PUB): required to bind tcp:// off loopback")
    authorized_keys_dir: str = param("", "folder of the clients' CURVE public keys (*.key); only they "
                                     "may connect to a socket bound off loopback")
    client_secret_key: str = param("", "CURVE secret key file of this side when the pose input "
                                   "connects off loopback")
    server_public_key: str = param("", "CURVE public key file of the pose publisher (off loopback)")


@dataclass
class RuntimeSettings:
    rate_hz: float = param(5.0, "main loop rate", min=0.1, max=200.0,
                           source="ours (a follow controller's update rate)")
    log_every_s: float = param(10.0, "period of the one-line status log (0 = never)", min=0.0)
    realtime: Union[bool, str] = param(
        "auto", "frame policy: true = grab the newest frame each tick, older ones are dropped and "
        "counted (live sources; a file is replayed at its own fps); false = read every frame in "
        "order, never drop (files: demo, eval); auto = true for camera:N/oak, false for files",
        choices=["auto", True, False])
    pace_ordered: bool = param(False, "with realtime false, also hold the loop to rate_hz "
                               "(false: a file is processed as fast as the stages allow)")
    background_nice: int = param(0, "the output writers (video encoder, files, streams) and the re-ID "
                                 "workers run this much nicer than the loop (Linux thread nice; 0 = "
                                 "the same priority): on a small CPU the kernel then gives the loop's "
                                 "detector and embedder the cores first and the queues absorb the rest",
                                 min=0, max=19, source="ours")
    idle_gate: bool = param(True, "a paced loop lets the re-ID workers start a unit of work (a training "
                            "step, a scoring job) only in its idle window, after the step and before "
                            "the next tick, so the step shares neither the cores nor the interpreter "
                            "with them (runtime/idle_gate.py); an unpaced loop never closes it", source="ours")
    idle_gate_margin: float = param(1.5, "a unit starts only when this times its recent p95 duration is "
                                    "left of the window", min=1.0, source="ours")
    idle_gate_max_wait_s: float = param(0.5, "a worker held this long at the gate with work in hand "
                                        "runs a unit anyway (the loop overran: no idle window)",
                                        min=0.0, source="ours (2.5 loop periods at 5 Hz)")
    idle_gate_min_share: float = param(0.2, "after such a forced unit, while no window comes, a worker "
                                       "may use this share of the time (a unit, then a pause)",
                                       min=0.0, max=1.0, source="ours")
    timing_window: int = param(20000, "latest samples per stage kept for percentiles "
                               "(n, mean, std, min, max cover the whole run)", min=10,
                               source="chosen here (> 1 h at 5 Hz)")
    frame_wait_s: float = param(1.0, "realtime: how long one wait for a new frame lasts before the "
                                "loop checks for stop and logs a stall", min=0.01)
    stall_warn_s: float = param(5.0, "log a warning when no frame arrived for this long", min=0.1)
    worker_join_timeout_s: float = param(5.0, "on shutdown, wait this long for each worker/output "
                                         "thread", min=0.0)
    watchdog_fraction: float = param(0.5, "ping WATCHDOG=1 at this fraction of WatchdogSec",
                                     min=0.05, max=0.9, source="sd_watchdog_enabled(3): half")
    status_every_s: float = param(5.0, "period of the systemd STATUS= line", min=0.1)
    max_consecutive_errors: int = param(10, "a frame whose processing raises is logged, counted and "
                                        "skipped; this many in a row end the run", min=1)
    reconnect_backoff_s: float = param(0.5, "a live source that failed is reopened after this wait; "
                                       "the wait doubles after each failed attempt", min=0.0)
    reconnect_max_backoff_s: float = param(10.0, "upper bound of the reconnect wait", min=0.0)
    reconnect_max_attempts: int = param(0, "reopen attempts per loss before the run ends "
                                        "(0 = keep trying; status reports source_lost meanwhile)", min=0)
    adopt_size_after: int = param(25, "frames of another size than the stream's are rejected; this "
                                  "many in a row make it the stream's size (a real mode change)", min=1)
    max_image_pixels: int = param(16_588_800, "a frame with more pixels is rejected by the frame check "
                                  "(counted as 'too many pixels'); 0 = no bound", min=0,
                                  source="ours: twice 4K UHD")
    control_endpoint: str = param("ipc://{runtime_dir}/control.sock", "ZeroMQ REP control socket of "
                                  "`edge-app serve` (set/clear target, status, timing); '' = off. "
                                  "{runtime_dir} = $RUNTIME_DIRECTORY (/run/edge-app under systemd); "
                                  "tcp:// off loopback needs zmq_auth (CURVE)")
    ipc_socket_mode: str = param("0660", "file mode of the ipc:// sockets (control, results PUB; octal)")
    ipc_socket_group: str = param("", "group of the ipc:// sockets ('' = the service's group; "
                                   "the follow controller joins it)")
    control_max_bytes: int = param(65536, "larger control messages are refused", min=64)
    control_max_depth: int = param(8, "control messages nested deeper are refused", min=2)
    control_snapshot_every_s: float = param(0.5, "the loop refreshes the status answered over the "
                                            "control socket this often", min=0.01)
    control_timing_every_s: float = param(5.0, "... and the timing document this often (never "
                                          "computed on request)", min=0.1)
    control_in_run: bool = param(False, "also open the control socket in `edge-app run`")
    control_reply_timeout_s: float = param(2.0, "a set/clear target command waits this long for the "
                                           "main loop to apply it", min=0.01)
    pose: PoseInputSettings = section(PoseInputSettings, "the robot pose input (map frame)")
    zmq_auth: ZmqAuthSettings = section(ZmqAuthSettings, "CURVE keys for ZeroMQ sockets off loopback")

    def validate(self):
        try:
            mode = int(self.ipc_socket_mode, 8)
        except ValueError:
            raise ConfigError(f"ipc_socket_mode: {self.ipc_socket_mode!r} is not octal") from None
        if mode & ~0o777 or mode & 0o007:
            raise ConfigError(f"ipc_socket_mode: {self.ipc_socket_mode!r}: others get no "
                              "access (0660 or narrower)")
        check_endpoint(self.control_endpoint, "control_endpoint", self.zmq_auth)


@dataclass
class OutputSettings:
    RENAMED: ClassVar[tuple] = (
        replaced("video_fourcc", "video_codec", "the video is chosen by codec name (vp9, vp8, mp4v, mjpg), "
                 "which also sets the container"),
    )
    plots: bool = param(True, "at the end of `edge-app run` write DIR/latency.png and DIR/rate.png (per-stage "
                        "latency histograms, published rate over time; needs the plots extra)")
    jsonl: bool = param(True, "write DIR/frames.jsonl")
    flush_every_s: float = param(1.0, "at most this much output is lost on a crash", min=0.0)
    jsonl_max_mb: float = param(0.0, "past this size frames.jsonl is kept as frames.jsonl.<N> (next free N, never overwritten) "
                                "(0 = never; set it for `serve`)", min=0.0)
    save_video: bool = param(False, "write the annotated video DIR/annotated.<webm|mp4|avi> (video_codec)")
    video_fps: float = param(0.0, "annotated video rate (0 = the source's rate, else rate_hz)", min=0.0)
    video_scale: float = param(1.0, "annotated video size as a fraction of the frame's (drawn at full "
                               "size, then shrunk; encoding cost falls with the pixel count)",
                               min=0.1, max=1.0, source="ours")
    video_codec: str = param("vp8", "annotated video: vp8 or vp9 -> annotated.webm (browsers play both; "
                             "vp9 is smaller but encodes several times slower: at 768x576 it cannot keep 5 fps on 2 cores), mp4v -> annotated.mp4 (MPEG-4 part 2, "
                             "which browsers do not play), mjpg -> annotated.avi",
                             choices=["vp9", "vp8", "mp4v", "mjpg"])
    dir: str = param("", "`serve` writes here; '' = $STATE_DIRECTORY (systemd) or ./out")
    blur_faces: bool = param(True, "every image kept or sent (thumbnails, annotated video, raw recording, "
                             "live image streams) has the faces pixelated, from the head keypoints",
                             source="ours (privacy by default)")
    face_keypoint_conf: float = param(0.3, "a head keypoint (nose, eyes, ears) above this confidence "
                                      "places the face; without one the top of the box is hidden",
                                      min=0.0, max=1.0)
    face_scale: float = param(2.5, "face region side = this x the spread of the head keypoints "
                              "(at least 0.3 x the box width)", min=1.0, source="ours")
    retention_max_mb: float = param(2000.0, "`serve`: the oldest runs (then this run's rotated files) "
                                    "are removed while everything under outputs.dir is larger "
                                    "(0 = no bound)", min=0.0, source="ours")
    retention_days: float = param(14.0, "`serve`: runs older than this are removed (0 = kept)", min=0.0,
                                  source="ours")
    retention_check_s: float = param(600.0, "how often `serve` applies the retention limits", min=1.0)
    queue_size: int = param(64, "frames each output may fall behind before it drops (counted)",
                            min=1, source="chosen here (~13 s at 5 Hz)")
    ordered_wait_s: float = param(10.0, "realtime false (files in order): a full output queue makes "
                                  "the loop wait up to this long before the frame is dropped for that "
                                  "output; realtime never waits", min=0.0)
    mcap: bool = param(False, "write DIR/results.mcap (results; opens in Foxglove)")
    mcap_ros2: bool = param(False, "encode the MCAP as ROS 2 messages (CDR, profile ros2) so "
                            "`ros2 bag` reads it too; false = JSON channels with a JSON schema")
    mcap_thumbnails: bool = param(False, "add JPEG thumbnails of the frames to the MCAP")
    thumbnail_width: int = param(320, "thumbnail width in px (height keeps the aspect)", min=16)
    thumbnail_jpeg_quality: int = param(70, "thumbnail JPEG quality", min=1, max=100)
    mcap_chunk_kb: int = param(1024, "MCAP chunk size (a crash loses at most one chunk)", min=4)
    mcap_max_mb: float = param(0.0, "finish results.mcap and keep it as results.mcap.<N> (next free N) beyond this "
                               "size, then start a new one (0 = never; set it for `serve`)", min=0.0)
    mcap_retry_s: float = param(10.0, "after a failed write (disk full) an MCAP recording (results.mcap, "
                                "the --record file) ends at its last chunk; this often its file is kept "
                                "as <stem>.cut<N>.mcap and a new one is tried", min=0.1,
                                source="chosen here (a few lost seconds per try, no churn on a full disk)")
    zmq: bool = param(False, "publish results on a ZeroMQ PUB socket")
    zmq_endpoint: str = param("ipc://{runtime_dir}/results.sock", "ZeroMQ PUB endpoint (bind); the "
                              "rules of runtime.control_endpoint (tcp:// off loopback needs CURVE)")
    zmq_topic: str = param("edge_app", "topic prefix: frames go out as '<topic>/frame', "
                           "the target as '<topic>/target'")
    zmq_hwm: int = param(10, "messages queued per subscriber before ZeroMQ drops", min=1)
    ros2: Ros2Settings = section(Ros2Settings, "ROS 2 names and frames (DDS output, ROS 2 MCAP, rclpy node)")
    dds: DdsSettings = section(DdsSettings, "the ROS 2 messages straight onto DDS (Cyclone DDS)")
    foxglove: FoxgloveSettings = section(FoxgloveSettings, "the Foxglove WebSocket server (`--foxglove`) "
                                         "and the results MCAP's image")

    def validate(self):
        if self.zmq and not self.zmq_endpoint:
            raise ConfigError("zmq_endpoint: empty while zmq is true")
        if self.mcap_thumbnails and not self.mcap:
            raise ConfigError("mcap_thumbnails: true needs mcap: true")


# The endpoint rule (runtime/zmq_socket.py binds and connects by it), here so that
# validating the settings needs no ZeroMQ.
def is_local(endpoint: str) -> bool:
    """True for ipc://, inproc:// and tcp:// on a loopback address."""
    scheme = endpoint.split("://", 1)[0]
    if scheme in ("ipc", "inproc"):
        return True
    if scheme != "tcp":
        return False
    host = urlsplit(endpoint).hostname or ""
    # tcp://eth0;127.0.0.1:5555-style source/interface prefixes are not local
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False   # '*', an interface or a host name: off the machine


def check_endpoint(endpoint: str, config_key: str, auth) -> None:
    """ConfigError when ``endpoint`` leaves the machine without CURVE keys in ``auth``."""
    if not endpoint or is_local(endpoint):
        return
    if not endpoint.startswith("tcp://"):
        raise ConfigError(f"{config_key}: {endpoint!r}: only ipc:// and tcp:// are supported")
    for key in ("server_secret_key", "authorized_keys_dir"):
        if not getattr(auth, key, ""):
            raise ConfigError(f"{config_key}: {endpoint!r} is reachable from other machines; it needs "
                              f"CURVE: set runtime.zmq_auth.{key} (or bind ipc:// or tcp://127.0.0.1)")
