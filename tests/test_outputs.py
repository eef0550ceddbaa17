"""Outputs: frames.jsonl, results MCAP (JSON and ROS 2), ZeroMQ PUB, annotated video."""
import json
import time

import cv2
import numpy as np
import pytest
import zmq

from edge_app.runtime.outputs.base import ThreadedOutput
from edge_app.runtime.outputs.jsonl import JsonlOutput
from edge_app.runtime.outputs.mcap_results import McapResults, read_results
from edge_app.runtime.outputs.video import VideoOutput, draw
from edge_app.runtime.outputs.zmq_pub import ZmqPublisher
from edge_app.types import Detections, FrameResult, TargetState, Track
from video_read import read_video


def record(i, target_xyz=(1.0, 0.0, 2.5)):
    kp = [[60.0 + k, 30.0 + 4 * k, 0.9] for k in range(17)]
    return {"schema": 1, "frame": i, "t": i * 0.2,
            "persons": [{"id": 3, "box": [40.0, 20.0, 90.0, 110.0], "score": 0.9, "keypoints": kp,
                         "xyz": [0.5, 0.1, 3.0], "group": 1},
                        {"id": 5, "box": [100.0, 25.0, 140.0, 110.0], "score": 0.8, "keypoints": None,
                         "xyz": None, "group": 1}],
            "groups": [{"id": 1, "box": [40.0, 20.0, 140.0, 110.0], "members": [3, 5]}],
            "crowded": False,
            "target": {"id": 3, "state": "tracking", "score": 0.97,
                       "xyz_map": list(target_xyz) if target_xyz else None, "velocity_map": None},
            "timing_ms": {"detect": 80.0}}


def image():
    img = np.zeros((120, 160, 3), np.uint8)
    img[:, :80] = (30, 90, 160)
    return img


def test_jsonl_lines_parse_and_are_flushed_before_close(tmp_path):
    out = JsonlOutput(tmp_path / "frames.jsonl", flush_every_s=0.05)
    for i in range(5):
        out.submit(record(i))
    time.sleep(0.4)
    # a crash now would keep these: they are on disk before close
    assert len((tmp_path / "frames.jsonl").read_text().splitlines()) == 5
    out.close()
    lines = [json.loads(x) for x in (tmp_path / "frames.jsonl").read_text().splitlines()]
    assert [r["frame"] for r in lines] == list(range(5)) and lines[0] == record(0)


def test_jsonl_rotates_past_its_size_limit(tmp_path):
    out = JsonlOutput(tmp_path / "frames.jsonl", max_bytes=3000)
    for i in range(10):
        out.submit(record(i))
    out.close()
    assert out.rotations >= 2
    files = [tmp_path / f"frames.jsonl.{n}" for n in range(1, out.rotations + 1)] + [tmp_path / "frames.jsonl"]
    frames = [json.loads(x)["frame"] for f in files for x in f.read_text().splitlines()]
    assert frames == list(range(10))     # rotation never overwrites: every line kept, none lost at a seam
    assert (tmp_path / "frames.jsonl.1").stat().st_size >= 3000


def test_jsonl_refuses_nan_rather_than_writing_invalid_json(tmp_path):
    out = JsonlOutput(tmp_path / "frames.jsonl")
    bad = record(0)
    bad["t"] = float("nan")
    out.submit(bad)
    out.submit(record(1))
    out.close()
    lines = (tmp_path / "frames.jsonl").read_text().splitlines()
    assert [json.loads(x)["frame"] for x in lines] == [1] and out.errors == 1


def decode_protobuf(schema, data):
    """Decode a protobuf MCAP message with the FileDescriptorSet its schema carries (no
    generated code: what Foxglove does with the file)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name)).FromString(data)


def test_mcap_typed_results_and_thumbnails_reopen(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "results.mcap"
    out = McapResults(path, ros2=False, thumbnails=True, thumbnail_width=80)
    for i in range(4):
        out.submit(record(i), image())
    out.close()
    assert read_results(path) == [record(i) for i in range(4)]
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic: (c.message_encoding, summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding)
                  for c in summary.channels.values()}
        assert topics == {"/edge_app/frame": ("json", "edge_app.FrameResult", "jsonschema"),
                          "/camera/image/compressed": ("protobuf", "foxglove.CompressedImage", "protobuf"),
                          "/edge_app/annotations": ("protobuf", "foxglove.ImageAnnotations", "protobuf"),
                          "/edge_app/scene": ("protobuf", "foxglove.SceneUpdate", "protobuf"),
                          "/tf": ("protobuf", "foxglove.FrameTransforms", "protobuf")}
        assert summary.statistics.message_count == 4 * 5
        got = {}
        for schema, channel, m in reader.iter_messages():
            if channel.message_encoding == "protobuf":
                got.setdefault(channel.topic, []).append((m.log_time, decode_protobuf(schema, m.data)))
    t, img = got["/camera/image/compressed"][1]
    jpg = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
    assert jpg.shape == (60, 80, 3) and img.format == "jpeg" and img.frame_id == "camera_color_optical_frame"
    assert t == 200_000_000 and (img.timestamp.seconds, img.timestamp.nanos) == (0, 200_000_000)
    ann = got["/edge_app/annotations"][0][1]
    # two person boxes + one skeleton (person 5 has no keypoints) + the group box, scaled to 80 px
    assert len(ann.points) == 4 and [p.type for p in ann.points].count(ann.points[0].LINE_LOOP) == 3
    assert ann.points[0].points[1].x == pytest.approx(90.0 * 0.5) and ann.points[0].thickness == 4.0  # the target
    assert [x.text for x in ann.texts] == ["TARGET #3 g1", "#5 g1", "group 1: 3,5"]
    scene = got["/edge_app/scene"][0][1]
    assert [e.id for e in scene.entities] == ["person/3"]      # person 5 has no position
    assert scene.entities[0].cubes[0].pose.position.z == pytest.approx(3.0)
    tf = got["/tf"][0][1].transforms[0]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("base_link", "camera_color_optical_frame")


@pytest.mark.parametrize("ros2", [False, True])
def test_mcap_rotates_past_its_size_limit_into_complete_files(tmp_path, ros2):
    from mcap.reader import make_reader

    path = tmp_path / "results.mcap"
    noise = np.random.default_rng(0).integers(0, 256, (120, 160, 3), dtype=np.uint8)  # JPEG ~10 kB
    out = McapResults(path, ros2=ros2, thumbnails=True, thumbnail_width=160, chunk_kb=4,
                      max_bytes=40_000, flush_every_s=0.0)
    for i in range(30):
        out.submit(record(i), noise, wait_s=5.0)
    assert out.close() and out.errors == 0
    assert out.stats()["rotations"] >= 2
    files = [tmp_path / f"results.mcap.{n}" for n in range(1, out.stats()["rotations"] + 1)] + [path]
    frames = [r["frame"] for f in files for r in read_results(f)]
    assert frames == list(range(30))                  # rotation never overwrites: every record kept
    for f in files:                                   # all finished: summary and index present
        with open(f, "rb") as fh:
            assert make_reader(fh).get_summary() is not None
    # past the limit by at most a frame plus the summary (the ROS 2 one repeats 9 full definitions)
    assert 40_000 <= (tmp_path / "results.mcap.1").stat().st_size < 40_000 + (30_000 if ros2 else 20_000)


def test_mcap_ros2_encoding_decodes_with_mcap_ros2(tmp_path):
    """The ROS 2 MCAP: full definitions from rosbags' type store decode with mcap-ros2-support,
    an independent CDR decoder (what `ros2 bag` and Foxglove do with the file)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = tmp_path / "results.mcap"
    out = McapResults(path, ros2=True, thumbnails=True, thumbnail_width=80)
    for i in range(3):
        out.submit(record(i, target_xyz=None if i == 1 else (1.0, 0.0, 2.5)), image())
    out.close()
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "ros2"
        schemas = {c.topic: reader.get_summary().schemas[c.schema_id].name
                   for c in reader.get_summary().channels.values()}
    assert schemas == {"/edge_app/frame": "std_msgs/msg/String", "/tf_static": "tf2_msgs/msg/TFMessage",
                       "/edge_app/persons": "vision_msgs/msg/Detection2DArray",
                       "/edge_app/persons_3d": "vision_msgs/msg/Detection3DArray",
                       "/edge_app/people": "edge_app_msgs/msg/PersonArray",
                       "/edge_app/groups": "edge_app_msgs/msg/GroupArray",
                       "/edge_app/target": "edge_app_msgs/msg/Target",
                       "/edge_app/target_pose": "geometry_msgs/msg/PoseStamped",
                       "/camera/image/compressed": "sensor_msgs/msg/CompressedImage"}
    msgs = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages():
            msgs.setdefault(channel.topic, []).append(msg)
    assert [json.loads(s.data)["frame"] for s in msgs["/edge_app/frame"]] == [0, 1, 2]
    dets = msgs["/edge_app/persons"][0].detections
    assert [d.id for d in dets] == ["3", "5"] and dets[0].bbox.size_x == pytest.approx(50.0)
    d3 = msgs["/edge_app/persons_3d"][0].detections
    assert len(d3) == 1 and d3[0].bbox.center.position.z == pytest.approx(3.0)   # person 5 has no xyz
    assert len(msgs["/edge_app/target_pose"]) == 2                                # frame 1: no map position
    assert msgs["/edge_app/target"][1].has_position is False
    assert msgs["/edge_app/target"][0].header.frame_id == "map" and msgs["/edge_app/target"][0].state == 1
    assert len(msgs["/edge_app/people"][0].persons[0].keypoints) == 17
    assert msgs["/edge_app/groups"][0].groups[0].member_ids == ["3", "5"]
    assert len(msgs["/tf_static"]) == 1
    img = msgs["/camera/image/compressed"][2]
    assert img.format == "jpeg" and img.header.stamp.nanosec == 400_000_000
    dec = cv2.imdecode(np.frombuffer(bytes(img.data), np.uint8), cv2.IMREAD_COLOR)
    assert dec.shape == (60, 80, 3)


@pytest.mark.realtime   # what a send costs is libzmq's own I/O thread on the real clock
def test_zmq_pub_topics_reach_a_subscriber_and_no_subscriber_costs_nothing():
    ctx = zmq.Context.instance()
    pub = ZmqPublisher("tcp://127.0.0.1:*", topic="robot1")
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.RCVTIMEO, 3000)
    sub.connect(pub.endpoint)
    sub.setsockopt(zmq.SUBSCRIBE, b"robot1/")
    time.sleep(0.3)   # slow joiner: let the subscription reach the publisher
    pub.submit(record(7))
    got = {}
    for _ in range(2):
        topic, body = sub.recv_multipart()
        got[topic] = json.loads(body)
    assert got[b"robot1/frame"] == record(7)
    assert got[b"robot1/target"] == {"frame": 7, "t": record(7)["t"], "target": record(7)["target"]}
    sub.close()
    t0 = time.perf_counter()
    for i in range(500):             # nobody listening: never blocks
        pub.submit(record(i))
    assert time.perf_counter() - t0 < 0.5
    assert pub.close()


def test_draw_marks_boxes_groups_and_target():
    res = FrameResult(frame=0, t=0.0, detections=Detections.empty(),
                      tracks=[Track(id=3, box=np.array([40, 20, 90, 110.0]), score=0.9)],
                      target=TargetState(id=3, state="tracking"))
    img = image()
    out = draw(img, res)
    assert out.shape == img.shape and not np.shares_memory(out, img)
    assert np.array_equal(img, image())                  # input untouched
    assert tuple(out[60, 40]) == (0, 0, 255)             # the target's box edge is red
    assert np.array_equal(out[5, 150], img[5, 150])      # far from everything: unchanged
    out2 = draw(img, record(0))                          # the jsonl dict works too
    assert tuple(out2[20, 120]) == (0, 215, 255)         # group box edge


def test_video_output_writes_a_webm_a_browser_plays(tmp_path):
    """VP9 in WebM (what Chrome, Firefox and Safari play), read back frame for frame."""
    path = tmp_path / "annotated.webm"
    v = VideoOutput(path, fps=5.0, codec="vp9")
    for i in range(6):
        v.submit(record(i), image())
    assert v.close()
    head = path.read_bytes()[:64]
    assert head[:4] == b"\x1a\x45\xdf\xa3" and b"webm" in head      # EBML header, DocType webm
    frames, fourcc = read_video(path)
    assert fourcc == "VP90" and len(frames) == 6 and frames[0].shape == (120, 160, 3)
    drawn = draw(image(), record(0))
    # the decoded frame is the annotated image, not the bare one (thin lines blur in 4:2:0)
    assert cv2.PSNR(frames[0], drawn) > cv2.PSNR(frames[0], image()) + 3


@pytest.mark.parametrize("codec, suffix, fourcc", [("vp8", ".webm", "VP80"), ("mp4v", ".mp4", "FMP4")])
def test_other_codecs(tmp_path, codec, suffix, fourcc):
    from edge_app.runtime.outputs.video import video_path

    path = video_path(tmp_path, codec)
    assert path.name == f"annotated{suffix}"
    v = VideoOutput(path, fps=5.0, codec=codec)
    for i in range(3):
        v.submit(record(i), image())
    assert v.close()
    frames, got = read_video(path)
    assert len(frames) == 3 and got.lower() == fourcc.lower()


class Stuck(ThreadedOutput):
    name = "stuck"

    def __init__(self):
        self.gate = __import__("threading").Event()
        super().__init__(queue_size=3)

    def _write(self, record, image):
        self.gate.wait()


def test_full_queue_drops_and_counts_instead_of_blocking():
    import threading

    s = Stuck()
    results = []
    th = threading.Thread(target=lambda: results.extend(s.submit(record(i)) for i in range(20)), daemon=True)
    th.start()
    th.join(30)        # liveness only: the sink never returns, so a blocking submit would hang here
    assert not th.is_alive() and len(results) == 20
    # queue of 3 (+ the one the stuck write holds, once its thread has taken it): the rest dropped
    assert results.count(False) == s.dropped and s.dropped in (16, 17)
    assert results[:3] == [True] * 3 and results[-1] is False
    assert not s.close(timeout=0.2)                     # a stuck sink: close gives up in time
    s.gate.set()


def test_a_codec_this_opencv_cannot_write_is_a_config_error(tmp_path, monkeypatch):
    from edge_app.params import ConfigError
    from edge_app.runtime.outputs import video

    monkeypatch.setitem(video.CODECS, "vp9", ("ZZZZ", ".webm"))
    with pytest.raises(ConfigError, match=r"outputs.video_codec: this OpenCV .* cannot write vp9 \(ZZZZ in "
                                          r"\.webm\); set outputs.video_codec to one of"):
        VideoOutput(tmp_path / "annotated.webm", fps=5.0, codec="vp9")
    assert list(tmp_path.iterdir()) == []                       # the probe file is gone
