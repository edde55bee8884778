"""ROS key formats and the CDR messages a ROS 2 camera publishes, turned into RGBDFrame fields."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from services.rosbridge.ros import (
    IMAGE,
    BadInput,
    CdrDecoder,
    camera_from_info,
    color_from_compressed,
    color_from_image,
    depth_from_image,
    ros_key,
    transforms_from_tf,
)
from tests.rosbridge import rosmsgs

DECODER = CdrDecoder()


def roundtrip(msg: object, msgtype: str) -> object:
    return DECODER.decode(rosmsgs.cdr(msg), msgtype)


def test_keys_of_both_formats() -> None:
    assert (
        ros_key("rmw_zenoh", "/camera/color/image_raw", IMAGE, domain=3)
        == "3/camera/color/image_raw/sensor_msgs::msg::dds_::Image_/*"
    )
    assert ros_key("ros2dds", "/tf", "tf2_msgs/msg/TFMessage", namespace="/bot1") == "bot1/tf"
    assert ros_key("ros2dds", "/tf", "tf2_msgs/msg/TFMessage") == "tf"
    assert DECODER.hash_rihs01(IMAGE).startswith("RIHS01_d31d41a9")  # rmw_zenoh's last key chunk
    with pytest.raises(ValueError):
        ros_key("ros2dds", "/camera/*", IMAGE)


def test_undecodable_cdr_is_bad_input() -> None:
    for payload in (b"", b"\x00\x01\x00\x00\xff\xff", rosmsgs.cdr(rosmsgs.tf_message([]))):
        with pytest.raises(BadInput) as e:
            DECODER.decode(payload, IMAGE)
        assert e.value.cause == "cdr"


def test_colour_encodings_and_row_padding() -> None:
    rgb = np.random.default_rng(0).integers(0, 255, (4, 5, 3), dtype=np.uint8)
    for encoding, pixels in (("rgb8", rgb), ("bgr8", rgb[:, :, ::-1]), ("rgba8", np.dstack([rgb, rgb[:, :, :1]]))):
        for pad in (0, 3):
            color = color_from_image(roundtrip(rosmsgs.image(7, pixels, encoding, pad=pad), IMAGE))
            assert color.data == rgb.tobytes(), (encoding, pad)
            assert (color.encoding, color.width, color.height, color.stamp_ns) == ("rgb8", 5, 4, 7)
            assert color.frame_id == "camera_color_optical_frame"
    with pytest.raises(BadInput) as e:
        color_from_image(roundtrip(rosmsgs.image(7, rgb[:, :, 0], "mono8"), IMAGE))
    assert e.value.cause == "encoding"
    short = rosmsgs.image(7, rgb, "rgb8")
    short.height = 5  # type: ignore[attr-defined]  # claims more rows than it carries
    with pytest.raises(BadInput) as e:
        color_from_image(roundtrip(short, IMAGE))
    assert e.value.cause == "size"


def test_depth_encodings() -> None:
    mm = np.array([[0, 1000, 65535], [250, 3, 4]], dtype=np.uint16)
    assert depth_from_image(roundtrip(rosmsgs.image(1, mm, "16UC1"), IMAGE)).data == mm.astype("<u2").tobytes()
    big = depth_from_image(roundtrip(rosmsgs.image(1, mm.astype(">u2"), "16UC1", pad=2), IMAGE))
    assert big.data == mm.astype("<u2").tobytes() and big.encoding == "16UC1"
    metres = np.array([[0.5, math.nan], [math.inf, 2.25]], dtype=np.float32)
    depth = depth_from_image(roundtrip(rosmsgs.image(1, metres, "32FC1"), IMAGE))
    assert depth.encoding == "32FC1" and depth.data == metres.astype("<f4").tobytes()  # NaN = no reading
    with pytest.raises(BadInput) as e:
        depth_from_image(roundtrip(rosmsgs.image(1, mm.astype(np.uint8), "8UC1"), IMAGE))
    assert e.value.cause == "encoding"


def test_compressed_colour_passes_through() -> None:
    ok, jpeg = cv2.imencode(".jpg", np.zeros((4, 4, 3), np.uint8))
    assert ok
    msg = roundtrip(
        rosmsgs.compressed(5, jpeg.tobytes(), "rgb8; jpeg compressed bgr8"), "sensor_msgs/msg/CompressedImage"
    )
    color = color_from_compressed(msg)
    assert (color.encoding, color.data, color.stamp_ns) == ("jpeg", jpeg.tobytes(), 5)
    with pytest.raises(BadInput):
        color_from_compressed(roundtrip(rosmsgs.compressed(5, b"x", "16UC1; compressedDepth"), msg.__msgtype__))


def test_camera_info_from_k() -> None:
    cam = camera_from_info(
        roundtrip(rosmsgs.camera_info(0, 64, 48, 50.0, 51.0, 31.5, 23.5), "sensor_msgs/msg/CameraInfo")
    )
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (64, 48, 50.0, 51.0, 31.5, 23.5)
    for bad, cause in (((0.0, 51.0), "invalid"), ((math.nan, 51.0), "non_finite")):
        info = rosmsgs.camera_info(0, 64, 48, bad[0], bad[1], 31.5, 23.5)
        with pytest.raises(BadInput) as e:
            camera_from_info(roundtrip(info, "sensor_msgs/msg/CameraInfo"))
        assert e.value.cause == cause


def test_tf_message_keeps_the_good_transforms() -> None:
    msg = rosmsgs.tf_message(
        [
            ("map", "odom", (1, 2, 3), (0, 0, 0, 1), 10),
            ("odom", "base_link", (math.nan, 0, 0), (0, 0, 0, 1), 10),
            ("base_link", "base_link", (0, 0, 0), (0, 0, 0, 1), 10),
        ]
    )
    good, bad = transforms_from_tf(roundtrip(msg, "tf2_msgs/msg/TFMessage"))
    assert [(t.parent, t.child, t.stamp_ns) for t in good] == [("map", "odom", 10)]
    assert np.allclose(good[0].T_parent_child[:3, 3], (1, 2, 3))
    assert [b.cause for b in bad] == ["non_finite", "invalid"]
