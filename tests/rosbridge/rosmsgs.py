"""ROS 2 messages for the tests, built and CDR-encoded with rosbags, as a ROS node would publish them."""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np
from rosbags.typesys import Stores, get_typestore

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types
OPTICAL_XYZW = (-0.5, 0.5, -0.5, 0.5)  # camera_link (x forward, z up) -> optical (z forward, y down), as in REP 103


def header(stamp_ns: int, frame_id: str) -> object:
    stamp = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def cdr(msg: object) -> bytes:
    return bytes(STORE.serialize_cdr(msg, msg.__msgtype__))  # type: ignore[attr-defined]


def image(
    stamp_ns: int, pixels: np.ndarray, encoding: str, frame_id: str = "camera_color_optical_frame", pad: int = 0
) -> object:
    """sensor_msgs/Image of ``pixels`` (H, W[, C]); ``pad`` extra bytes at the end of every row."""
    h, w = pixels.shape[:2]
    rows = np.ascontiguousarray(pixels).view(np.uint8).reshape(h, -1)
    if pad:
        rows = np.concatenate([rows, np.full((h, pad), 0xEE, np.uint8)], axis=1)
    return T["sensor_msgs/msg/Image"](
        header=header(stamp_ns, frame_id),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=int(pixels.dtype.byteorder == ">"),
        step=rows.shape[1],
        data=rows.reshape(-1).copy(),
    )


def compressed(stamp_ns: int, data: bytes, fmt: str) -> object:
    return T["sensor_msgs/msg/CompressedImage"](
        header=header(stamp_ns, "camera_color_optical_frame"), format=fmt, data=np.frombuffer(data, np.uint8).copy()
    )


def camera_info(stamp_ns: int, width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> object:
    k = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], dtype=np.float64)
    p = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], dtype=np.float64)
    return T["sensor_msgs/msg/CameraInfo"](
        header=header(stamp_ns, "camera_color_optical_frame"),
        height=height,
        width=width,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=k,
        r=np.eye(3).reshape(9),
        p=p,
        binning_x=0,
        binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def tf_message(edges: Sequence[tuple[str, str, Sequence[float], Sequence[float], int]]) -> object:
    """TFMessage of (parent, child, xyz, quaternion xyzw, stamp_ns) edges."""
    transforms = []
    for parent, child, xyz, q, stamp in edges:
        transform = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        transforms.append(
            T["geometry_msgs/msg/TransformStamped"](
                header=header(stamp, parent), child_frame_id=child, transform=transform
            )
        )
    return T["tf2_msgs/msg/TFMessage"](transforms=transforms)


def rmw_attachment(seq: int, stamp_ns: int, gid: bytes = bytes(range(16))) -> bytes:
    """rmw_zenoh's 33-byte attachment: sequence number, source timestamp, GID (length-prefixed)."""
    return struct.pack("<qq", seq, stamp_ns) + bytes([len(gid)]) + gid
