"""MCAP recording of results (the frames.jsonl schema) with optional JPEG thumbnails.

Two encodings, both open in Foxglove:
- JSON (default): ``/edge_app/frame`` carries each frames.jsonl record under a JSON
  schema; thumbnails are ``foxglove.CompressedImage`` on ``/edge_app/thumbnail``.
- ROS 2 (``ros2=True``, profile ``ros2``, CDR via mcap-ros2-support; ``ros2 bag`` reads it):
  ``/edge_app/frame`` std_msgs/msg/String holding the same JSON record,
  ``/edge_app/persons`` geometry_msgs/msg/PoseArray (camera-frame positions),
  ``/edge_app/target`` geometry_msgs/msg/PointStamped (map frame, when known),
  ``/edge_app/thumbnail/compressed`` sensor_msgs/msg/CompressedImage.
Log times are the frames' own times (``t``), so the recording replays on the source clock.
``close`` finishes the file (summary + index); a file cut short by a crash still reads
with a streaming reader (``read_results(path, partial=True)``) up to its last complete
chunk; the chunk in progress is written every ``flush_every_s``, so a crash loses at most
that much. The file is a ``sources.mcap_file.McapFile``: a failed write (disk full) cuts it
back to its last complete chunk (the frames until the retry are counted as errors, the loop
goes on), and every ``retry_s`` it is kept as ``results.cut<N>.mcap`` and a new
``results.mcap`` is tried; a file removed under the running output is started again at the
next flush. Past ``max_bytes`` (0 = never) the file is finished (summary and index written)
and renamed ``<name>.1``, replacing the previous one, and a new file starts: a long-running
service keeps at most two files' worth on disk (and any cut ones).
"""
from __future__ import annotations

import base64
import json
from pathlib import Path

import cv2

from edge_app.runtime.outputs.base import ThreadedOutput
from edge_app.sources.mcap_file import McapFile


FRAME_TOPIC = "/edge_app/frame"
THUMB_TOPIC_JSON = "/edge_app/thumbnail"
THUMB_TOPIC_ROS2 = "/edge_app/thumbnail/compressed"
PERSONS_TOPIC = "/edge_app/persons"
TARGET_TOPIC = "/edge_app/target"
CAMERA_FRAME_ID = "camera"
MAP_FRAME_ID = "map"

_NUM = {"type": "number"}
_VEC3 = {"type": ["array", "null"], "items": _NUM}
FRAME_JSON_SCHEMA = {
    "title": "edge_app.FrameResult",
    "description": "one frame of edge_app results (frames.jsonl line, schema 1)",
    "type": "object",
    "properties": {
        "schema": {"type": "integer"},
        "frame": {"type": "integer"},
        "t": _NUM,
        "persons": {"type": "array", "items": {"type": "object", "properties": {
            "id": {"type": ["integer", "null"]},
            "box": {"type": "array", "items": _NUM},
            "score": _NUM,
            "keypoints": {"type": ["array", "null"], "items": {"type": "array", "items": _NUM}},
            "xyz": _VEC3,
            "group": {"type": ["integer", "null"]}}}},
        "groups": {"type": "array", "items": {"type": "object", "properties": {
            "id": {"type": "integer"}, "box": {"type": "array", "items": _NUM},
            "members": {"type": "array", "items": {"type": "integer"}}}}},
        "crowded": {"type": "boolean"},
        "target": {"type": "object", "properties": {
            "id": {"type": ["integer", "null"]}, "state": {"type": "string"},
            "score": {"type": ["number", "null"]}, "xyz_map": _VEC3, "velocity_map": _VEC3}},
        "timing_ms": {"type": "object", "additionalProperties": _NUM},
    },
}
FOXGLOVE_COMPRESSED_IMAGE_SCHEMA = {
    "title": "foxglove.CompressedImage",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"},
                                                       "nsec": {"type": "integer"}}},
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}

_SEP = "=" * 80 + "\n"
_HEADER = ("MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n" + _SEP +
           "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")
_POINT = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
ROS2_MSGDEFS = {
    "std_msgs/msg/String": "string data\n",
    "sensor_msgs/msg/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n" + _SEP + _HEADER,
    "geometry_msgs/msg/PointStamped": "std_msgs/Header header\ngeometry_msgs/Point point\n" + _SEP + _HEADER
                                      + _SEP + _POINT,
    "geometry_msgs/msg/PoseArray": (
        "std_msgs/Header header\ngeometry_msgs/Pose[] poses\n" + _SEP + _HEADER + _SEP +
        "MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"
        + _SEP + _POINT + _SEP +
        "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"),
}


def _stamp(t: float) -> tuple:
    ns = max(0, int(round(float(t) * 1e9)))
    return ns, ns // 1_000_000_000, ns % 1_000_000_000


def make_thumbnail(image, width: int, quality: int) -> bytes:
    """JPEG bytes of ``image`` scaled to ``width`` (never enlarged)."""
    h, w = image.shape[:2]
    if w > width:
        image = cv2.resize(image, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding of a thumbnail failed")
    return buf.tobytes()


class McapResults(ThreadedOutput):
    name = "mcap"

    def __init__(self, path: str | Path, ros2: bool = False, thumbnails: bool = False,
                 thumbnail_width: int = 320, jpeg_quality: int = 70, chunk_kb: int = 1024,
                 queue_size: int = 64, metadata: dict | None = None, flush_every_s: float = 1.0,
                 max_bytes: int = 0, retry_s: float = 10.0):
        self.ros2 = ros2
        self.thumbnails = thumbnails
        self.wants_image = thumbnails
        self.thumbnail_width = thumbnail_width
        self.jpeg_quality = jpeg_quality
        self.chunk = int(chunk_kb) * 1024
        self.metadata = metadata
        self.max_bytes = int(max_bytes)
        self._file = McapFile(path, self._start, retry_s)
        self.path = self._file.path
        super().__init__(queue_size, flush_every_s)

    def _start(self, fh):
        """A new file on ``fh``: schemas and channels; returns the underlying mcap Writer."""
        from mcap.writer import CompressionType

        self._seq = 0
        if self.ros2:
            from mcap_ros2.writer import Writer as Ros2Writer

            self._w = Ros2Writer(fh, chunk_size=self.chunk, compression=CompressionType.ZSTD)
            self._schemas = {name: self._w.register_msgdef(name, text) for name, text in ROS2_MSGDEFS.items()}
            mcap = self._w._writer   # the underlying mcap Writer (flush, finish)
        else:
            from mcap.writer import Writer

            self._w = mcap = Writer(fh, chunk_size=self.chunk, compression=CompressionType.ZSTD)
            self._w.start(profile="", library="edge_app")
            frame_schema = self._w.register_schema("edge_app.FrameResult", "jsonschema",
                                                   json.dumps(FRAME_JSON_SCHEMA).encode())
            self._frame_channel = self._w.register_channel(FRAME_TOPIC, "json", frame_schema)
            if self.thumbnails:
                thumb_schema = self._w.register_schema(
                    "foxglove.CompressedImage", "jsonschema",
                    json.dumps(FOXGLOVE_COMPRESSED_IMAGE_SCHEMA).encode())
                self._thumb_channel = self._w.register_channel(THUMB_TOPIC_JSON, "json", thumb_schema)
        if self.metadata:
            self._w.add_metadata("edge_app", {str(k): str(v) for k, v in self.metadata.items()})
        return mcap

    def _flush(self) -> None:
        """End the chunk in progress and write it: a crash loses at most one flush period."""
        self._file.flush()

    def _write(self, record: dict, image) -> None:
        self._file.write(lambda: self._write_messages(record, image))
        if self.max_bytes and self._file.tell() >= self.max_bytes:
            self._file.rotate()

    def _write_messages(self, record: dict, image) -> None:
        ns, sec, nsec = _stamp(record.get("t", 0.0))
        self._seq += 1
        body = json.dumps(record, separators=(",", ":"), allow_nan=False)
        thumb = None
        if self.thumbnails and image is not None:
            thumb = make_thumbnail(image, self.thumbnail_width, self.jpeg_quality)
        if not self.ros2:
            self._w.add_message(self._frame_channel, log_time=ns, data=body.encode(),
                                publish_time=ns, sequence=self._seq)
            if thumb is not None:
                msg = {"timestamp": {"sec": sec, "nsec": nsec}, "frame_id": CAMERA_FRAME_ID,
                       "data": base64.b64encode(thumb).decode("ascii"), "format": "jpeg"}
                self._w.add_message(self._thumb_channel, log_time=ns, data=json.dumps(msg).encode(),
                                    publish_time=ns, sequence=self._seq)
            return
        s = self._schemas
        header = {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": CAMERA_FRAME_ID}
        self._w.write_message(FRAME_TOPIC, s["std_msgs/msg/String"], {"data": body},
                              log_time=ns, publish_time=ns, sequence=self._seq)
        poses = [{"position": {"x": p["xyz"][0], "y": p["xyz"][1], "z": p["xyz"][2]},
                  "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
                 for p in record.get("persons", []) if p.get("xyz") is not None]
        self._w.write_message(PERSONS_TOPIC, s["geometry_msgs/msg/PoseArray"],
                              {"header": header, "poses": poses}, log_time=ns, publish_time=ns,
                              sequence=self._seq)
        xyz = (record.get("target") or {}).get("xyz_map")
        if xyz is not None and all(v is not None for v in xyz):
            self._w.write_message(TARGET_TOPIC, s["geometry_msgs/msg/PointStamped"],
                                  {"header": dict(header, frame_id=MAP_FRAME_ID),
                                   "point": {"x": xyz[0], "y": xyz[1], "z": xyz[2]}},
                                  log_time=ns, publish_time=ns, sequence=self._seq)
        if thumb is not None:
            self._w.write_message(THUMB_TOPIC_ROS2, s["sensor_msgs/msg/CompressedImage"],
                                  {"header": header, "format": "jpeg", "data": thumb},
                                  log_time=ns, publish_time=ns, sequence=self._seq)

    def _close(self) -> None:
        self._file.close()

    def stats(self) -> dict:
        return dict(super().stats(), **self._file.stats())


def read_results(path: str | Path, partial: bool = False) -> list:
    """The frame records of a results MCAP (either encoding), in log-time order.
    ``partial``: a file cut short (crash) is read front to back up to its last whole record."""
    if partial:
        return _read_partial(path)
    from mcap.reader import make_reader

    out = []
    decoders: dict = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages(topics=[FRAME_TOPIC], log_time_order=True):
            if channel.message_encoding == "json":
                out.append(json.loads(message.data))
                continue
            dec = decoders.get(channel.id)
            if dec is None:
                from mcap_ros2.decoder import DecoderFactory

                dec = decoders[channel.id] = DecoderFactory().decoder_for(channel.message_encoding, schema)
            out.append(json.loads(dec(message.data).data))
    return out


def _read_partial(path) -> list:
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    out, schemas, channels, decoders = [], {}, {}, {}
    with open(path, "rb") as fh:
        try:
            for rec in StreamReader(fh, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None or ch.topic != FRAME_TOPIC:
                        continue
                    if ch.message_encoding == "json":
                        out.append(json.loads(rec.data))
                        continue
                    dec = decoders.get(ch.id)
                    if dec is None:
                        from mcap_ros2.decoder import DecoderFactory

                        dec = decoders[ch.id] = DecoderFactory().decoder_for(ch.message_encoding,
                                                                             schemas.get(ch.schema_id))
                    out.append(json.loads(dec(rec.data).data))
        except Exception:  # noqa: BLE001 - the truncated tail: everything before it is kept
            pass
    return out
