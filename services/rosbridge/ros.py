"""ROS 2 side of the bridge: Zenoh key formats and CDR messages (via rosbags) turned into our fields (pure).

Nothing here imports zenoh: the functions take payload bytes and decoded messages, and raise
:class:`BadInput` with a cause (``cdr``, ``encoding``, ``size``, ``non_finite``, ``invalid``) for anything
the bridge must drop.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from rosbags.typesys import Stores, get_typestore

from services.rosbridge.settings import RosMode
from services.rosbridge.tf import frame_name, transform_from_ros
from shared.geometry import F64
from shared.messages import CameraInfo, DepthEncoding, RgbEncoding

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

# sensor_msgs/Image colour encodings we accept: bytes per pixel and the OpenCV conversion to RGB (None: as is)
COLOR_ENCODINGS: dict[str, tuple[int, int | None]] = {
    "rgb8": (3, None),
    "bgr8": (3, cv2.COLOR_BGR2RGB),
    "rgba8": (4, cv2.COLOR_RGBA2RGB),
    "bgra8": (4, cv2.COLOR_BGRA2RGB),
}
DEPTH_ENCODINGS: dict[str, tuple[DepthEncoding, np.dtype[Any]]] = {
    "16UC1": ("16UC1", np.dtype("<u2")),
    "mono16": ("16UC1", np.dtype("<u2")),
    "32FC1": ("32FC1", np.dtype("<f4")),
}


class BadInput(ValueError):
    """A ROS message the bridge cannot use; ``cause`` is the drop counter's label."""

    def __init__(self, cause: str, detail: str) -> None:
        super().__init__(f"{cause}: {detail}")
        self.cause = cause
        self.detail = detail


# ------------------------------------------------------------------------------ keys


def dds_type_name(msgtype: str) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs::msg::dds_::Image_`` (the type chunk of rmw_zenoh keys)."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_key(mode: RosMode, topic: str, msgtype: str, domain: int = 0, namespace: str = "") -> str:
    """The Zenoh key expression a ROS 2 topic appears on.

    rmw_zenoh: ``<domain>/<topic>/<pkg::msg::dds_::Type_>/*`` (any RIHS01 type hash);
    zenoh-bridge-ros2dds: ``<namespace>/<topic>`` (no type or hash in the key).
    """
    name = topic.strip("/")
    if not name or "//" in name or any(c in name for c in "*$?#"):
        raise ValueError(f"ROS topic {topic!r} is not a plain topic name")
    if mode == "rmw_zenoh":
        return f"{domain}/{name}/{dds_type_name(msgtype)}/*"
    prefix = namespace.strip("/")
    return f"{prefix}/{name}" if prefix else name


# --------------------------------------------------------------------------- decoding


class CdrDecoder:
    """CDR payloads (with their 4-byte encapsulation header) to rosbags message objects; built once."""

    def __init__(self) -> None:
        self._store = get_typestore(Stores.ROS2_JAZZY)

    def decode(self, payload: bytes, msgtype: str) -> Any:
        """Decode one payload; large arrays (``data``) are read-only views into ``payload``. Raises BadInput."""
        try:
            return self._store.deserialize_cdr(payload, msgtype)
        except Exception as e:  # rosbags raises SerdeError, but garbage can also fail in numpy or str decoding
            raise BadInput("cdr", f"not a CDR {msgtype}: {e}") from e

    def hash_rihs01(self, msgtype: str) -> str:
        return str(self._store.hash_rihs01(msgtype))


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


@dataclass(frozen=True)
class Color:
    """A colour image ready for RGBDFrame: ``rgb8`` H·W·3 bytes, or jpeg/png bytes of unknown size."""

    stamp_ns: int
    frame_id: str
    encoding: RgbEncoding
    data: bytes
    width: int  # 0 for compressed images (their size is checked by whoever decodes them)
    height: int


@dataclass(frozen=True)
class Depth:
    stamp_ns: int
    encoding: DepthEncoding
    data: bytes
    width: int
    height: int


def _rows(msg: Any, bytes_per_pixel: int, what: str) -> np.ndarray[Any, np.dtype[np.uint8]]:
    """The image's (H, W·bpp) bytes without row padding; raises BadInput on a size mismatch."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * bytes_per_pixel
    if h <= 0 or w <= 0 or step < row or len(msg.data) < step * h:
        raise BadInput(
            "size", f"{what} {w}x{h} {msg.encoding} with step {step} needs {step * h} bytes, has {len(msg.data)}"
        )
    data = np.asarray(msg.data, dtype=np.uint8)[: step * h]
    return data.reshape(h, step)[:, :row]


def color_from_image(msg: Any) -> Color:
    """sensor_msgs/Image in rgb8, bgr8, rgba8 or bgra8 -> rgb8. Raises BadInput."""
    encoding = str(msg.encoding)
    if encoding not in COLOR_ENCODINGS:
        raise BadInput("encoding", f"colour encoding {encoding!r} (supported: {', '.join(COLOR_ENCODINGS)})")
    bpp, conversion = COLOR_ENCODINGS[encoding]
    pixels = _rows(msg, bpp, "colour image").reshape(int(msg.height), int(msg.width), bpp)
    rgb = pixels if conversion is None else cv2.cvtColor(pixels, conversion)  # ~5x numpy's channel indexing
    return Color(
        stamp_ns(msg.header), frame_name(msg.header.frame_id), "rgb8", rgb.tobytes(), int(msg.width), int(msg.height)
    )


def color_from_compressed(msg: Any) -> Color:
    """sensor_msgs/CompressedImage (image_transport ``compressed``: jpeg or png) -> passed through. Raises BadInput."""
    fmt = str(msg.format).lower()
    if "compresseddepth" in fmt:
        raise BadInput("encoding", f"compressed format {msg.format!r} is a depth format, not colour")
    encoding: RgbEncoding
    if "jpeg" in fmt or "jpg" in fmt:
        encoding = "jpeg"
    elif "png" in fmt:
        encoding = "png"
    else:
        raise BadInput("encoding", f"compressed format {msg.format!r} (supported: jpeg, png)")
    if len(msg.data) == 0:
        raise BadInput("size", "compressed image has no data")
    return Color(stamp_ns(msg.header), frame_name(msg.header.frame_id), encoding, bytes(msg.data), 0, 0)


def depth_from_image(msg: Any) -> Depth:
    """sensor_msgs/Image in 16UC1/mono16 (units, usually mm) or 32FC1 (metres) -> little-endian bytes."""
    encoding = str(msg.encoding)
    if encoding not in DEPTH_ENCODINGS:
        raise BadInput("encoding", f"depth encoding {encoding!r} (supported: {', '.join(DEPTH_ENCODINGS)})")
    ours, dtype = DEPTH_ENCODINGS[encoding]
    rows = _rows(msg, dtype.itemsize, "depth image")
    values = np.ascontiguousarray(rows).view(dtype.newbyteorder(">") if msg.is_bigendian else dtype)
    data = values.astype(dtype, copy=False).tobytes()  # non-finite 32FC1 stays: "no reading" in our protocol
    return Depth(stamp_ns(msg.header), ours, data, int(msg.width), int(msg.height))


def camera_from_info(msg: Any) -> CameraInfo:
    """Intrinsics from sensor_msgs/CameraInfo's K (row-major 3x3). Distortion is ignored: use rectified
    or registered images, as depth cameras publish them. Raises BadInput."""
    k = np.asarray(msg.k, dtype=np.float64)
    if k.shape != (9,) or not np.isfinite(k).all():
        raise BadInput("non_finite", f"camera_info K is not 9 finite values: {k.tolist()}")
    fx, fy, cx, cy = float(k[0]), float(k[4]), float(k[2]), float(k[5])
    w, h = int(msg.width), int(msg.height)
    if fx <= 0 or fy <= 0 or w <= 0 or h <= 0 or w > 16384 or h > 16384:
        raise BadInput("invalid", f"camera_info {w}x{h} fx={fx} fy={fy} (uncalibrated?)")
    return CameraInfo(width=w, height=h, fx=fx, fy=fy, cx=cx, cy=cy)


@dataclass(frozen=True)
class StampedTransform:
    parent: str
    child: str
    T_parent_child: F64
    stamp_ns: int


def transforms_from_tf(msg: Any) -> tuple[list[StampedTransform], list[BadInput]]:
    """The usable transforms of a tf2_msgs/TFMessage, and one BadInput per transform that is not."""
    good: list[StampedTransform] = []
    bad: list[BadInput] = []
    for ts in msg.transforms:
        t, q = ts.transform.translation, ts.transform.rotation
        parent, child = frame_name(ts.header.frame_id), frame_name(ts.child_frame_id)
        try:
            T = transform_from_ros((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))
        except ValueError as e:
            cause = "non_finite" if "non-finite" in str(e) else "invalid"
            bad.append(BadInput(cause, f"{parent} -> {child}: {e}"))
            continue
        if not parent or not child or parent == child:
            bad.append(BadInput("invalid", f"transform {parent!r} -> {child!r} does not join two frames"))
            continue
        good.append(StampedTransform(parent, child, T, stamp_ns(ts.header)))
    return good, bad
