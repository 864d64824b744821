"""Other tools' MCAPs: Foxglove JSON image topics (mcap writer) and a ROS 2 bag (mcap_ros2 writer)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.writer import Writer
from mcap_ros2.writer import Writer as Ros2Writer

from obeyed_core.datasets import DatasetError
from obeyed_core.datasets.mapping import sidecar_path
from obeyed_core.datasets.mcap_source import McapRecording
from obeyed_core.record import foxglove as fg

H, W, N = 40, 56, 5
K = [[50.0, 0, W / 2], [0, 50.0, H / 2], [0, 0, 1]]
T0 = 1_700_000_000_000_000_000


def _img(i: int, grey: int) -> np.ndarray:
    img = np.full((H, W, 3), grey, np.uint8)
    img[:, : W // 2, 0] = 20 + 30 * i
    return img


def _red_code(img: np.ndarray) -> int:
    return round((float(img[5:-5, 4 : W // 2 - 4, 0].mean()) - 20) / 30)


def write_foxglove(path: Path, *, depth: bool = True) -> Path:
    """What the Foxglove SDK's JSON channels hold: foxglove schemas, base64 bytes."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="another-tool 1.0")
        sid = {n: w.register_schema(n, "jsonschema", fg.schema_bytes(n))
               for n in ("foxglove.CompressedImage", "foxglove.RawImage", "foxglove.CameraCalibration")}
        ch = {"/front_camera/image": w.register_channel("/front_camera/image", "json", sid["foxglove.CompressedImage"]),
              "/front_camera/calibration": w.register_channel("/front_camera/calibration", "json",
                                                              sid["foxglove.CameraCalibration"]),
              "/wrist_camera/image": w.register_channel("/wrist_camera/image", "json", sid["foxglove.RawImage"])}
        if depth:
            ch["/front_camera/depth"] = w.register_channel("/front_camera/depth", "json", sid["foxglove.RawImage"])
        for i in range(N):
            t = T0 + i * 100_000_000
            ok, jpg = cv2.imencode(".png", cv2.cvtColor(_img(i, 90), cv2.COLOR_RGB2BGR))
            msgs = {"/front_camera/image": fg.compressed_image(t, "front", jpg.tobytes(), "png"),
                    "/front_camera/calibration": fg.camera_calibration(t, "front", np.array(K), W, H),
                    "/wrist_camera/image": fg.raw_image(t + 3_000_000, "wrist", _img(i, 170), "rgb8")}
            if depth:
                msgs["/front_camera/depth"] = fg.raw_image(t, "front", np.full((H, W), 800 + i, np.uint16), "16UC1")
            for topic, msg in msgs.items():
                w.add_message(ch[topic], log_time=t, publish_time=t, data=json.dumps(msg).encode())
        w.finish()
    return path


HEADER = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec"""
COMPRESSED = "std_msgs/Header header\nstring format\nuint8[] data\n" + HEADER
IMAGE = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\n"
         "uint8[] data\n" + HEADER)
CAMERA_INFO = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\n"
               "float64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\n"
               "sensor_msgs/RegionOfInterest roi\n" + HEADER + "\n"
               "================================================================================\n"
               "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\n"
               "bool do_rectify")
JOINTS = ("std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
          + HEADER)


def write_ros2(path: Path) -> Path:
    """A ROS 2 bag as `ros2 bag record -s mcap` stores it: CDR messages with ros2msg schemas."""
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        sc = {n: w.register_msgdef(n, d) for n, d in (("sensor_msgs/msg/CompressedImage", COMPRESSED),
                                                       ("sensor_msgs/msg/Image", IMAGE),
                                                       ("sensor_msgs/msg/CameraInfo", CAMERA_INFO),
                                                       ("sensor_msgs/msg/JointState", JOINTS))}
        for i in range(N):
            t = T0 + i * 100_000_000
            hdr = {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "cam"}
            ok, jpg = cv2.imencode(".png", cv2.cvtColor(_img(i, 90), cv2.COLOR_RGB2BGR))
            w.write_message("/camera/color/image_raw/compressed", sc["sensor_msgs/msg/CompressedImage"],
                            {"header": hdr, "format": "png", "data": jpg.tobytes()}, log_time=t, publish_time=t)
            w.write_message("/camera/color/camera_info", sc["sensor_msgs/msg/CameraInfo"],
                            {"header": hdr, "height": H, "width": W, "distortion_model": "plumb_bob", "d": [0.0] * 5,
                             "k": sum(K, []), "r": [1.0, 0, 0, 0, 1, 0, 0, 0, 1], "p": [0.0] * 12, "binning_x": 0,
                             "binning_y": 0, "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0,
                                                     "do_rectify": False}}, log_time=t, publish_time=t)
            bgr = _img(i, 170)[..., ::-1].copy()
            w.write_message("/wrist/image_raw", sc["sensor_msgs/msg/Image"],
                            {"header": hdr, "height": H, "width": W, "encoding": "bgr8", "is_bigendian": 0,
                             "step": W * 3, "data": bgr.tobytes()}, log_time=t + 1_000_000, publish_time=t)
            depth = np.full((H, W), 0.5 + 0.1 * i, np.float32)
            w.write_message("/camera/depth/image_raw", sc["sensor_msgs/msg/Image"],
                            {"header": hdr, "height": H, "width": W, "encoding": "32FC1", "is_bigendian": 0,
                             "step": W * 4, "data": depth.tobytes()}, log_time=t, publish_time=t)
            w.write_message("/joint_states", sc["sensor_msgs/msg/JointState"],
                            {"header": hdr, "name": [f"j{k}" for k in range(7)], "position": [0.1 * i] * 7,
                             "velocity": [], "effort": []}, log_time=t, publish_time=t)
        w.finish()
    return path


def test_foxglove_topics(tmp_path: Path) -> None:
    path = write_foxglove(tmp_path / "rec.mcap")
    with McapRecording(path) as rec:
        assert rec.image_topics == ["/front_camera/image", "/wrist_camera/image"]
        assert rec.depth_topics == ["/front_camera/depth"]
        m = rec.mapping
        assert (m.base, m.wrist, m.depth) == ("/front_camera/image", "/wrist_camera/image",
                                              {"base": "/front_camera/depth"})
        assert len(rec) == N and rec.meta["policy"] == "dataset" and rec.meta["frames"] == N
        np.testing.assert_allclose(rec.stamps, np.arange(N) * 0.1, atol=1e-9)
        for i in range(N):
            fr = rec.frame(i)
            assert _red_code(fr.base.rgb) == i and _red_code(fr.wrist.rgb) == i
            assert abs(float(fr.wrist.rgb[:, -5:].mean()) - 170) < 1
            np.testing.assert_allclose(fr.base.K, K)
            assert fr.base.depth is not None and abs(float(fr.base.depth.mean()) - (0.8 + i / 1000)) < 1e-6
            assert fr.wrist.depth is None and fr.wrist.K is None
    assert not sidecar_path(path).exists()  # a guess is only saved when the user keeps it


def test_ros2_bag(tmp_path: Path) -> None:
    path = write_ros2(tmp_path / "bag_0.mcap")
    with McapRecording(path) as rec:
        m = rec.mapping
        assert m.base == "/camera/color/image_raw/compressed" and m.wrist == "/wrist/image_raw"
        assert m.depth == {"base": "/camera/depth/image_raw"}
        t, q = rec.joint_series()
        np.testing.assert_allclose(q[:, 0], 0.1 * np.arange(N))
        for i in range(N):
            fr = rec.frame(i)
            assert _red_code(fr.base.rgb) == i
            assert abs(float(fr.wrist.rgb[:, -5:, :].mean()) - 170) < 1  # bgr8 turned to RGB
            assert _red_code(fr.wrist.rgb) == i
            np.testing.assert_allclose(fr.base.K, K)
            np.testing.assert_allclose(fr.base.depth, 0.5 + 0.1 * i, atol=1e-6)
            np.testing.assert_allclose(fr.q, [0.1 * i] * 7)


def test_topic_selection_and_errors(tmp_path: Path) -> None:
    path = write_foxglove(tmp_path / "rec.mcap", depth=False)
    with McapRecording(path) as rec:
        rec.save_mapping(rec.mapping.edited(base="/wrist_camera/image", wrist="/front_camera/image"))
    with McapRecording(path) as rec:
        assert abs(float(rec.frame(0).base.rgb[:, -5:].mean()) - 170) < 1
        with pytest.raises(DatasetError, match="camera key '/nope' .* is not in the dataset"):
            rec.save_mapping(rec.mapping.edited(base="/nope"))
    with pytest.raises(DatasetError, match="does not exist"):
        McapRecording(tmp_path / "missing.mcap")
