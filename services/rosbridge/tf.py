"""A small tf2 buffer: the latest transform per (parent, child) edge, composed along the frame tree (pure).

Unlike tf2 it keeps no history and does not interpolate: a lookup composes the newest transform of every
edge on the path, and reports the stamps of the dynamic edges it used so the caller can refuse stale ones.
Static edges (``/tf_static``) are kept forever; a dynamic edge is replaced by any newer-stamped one.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from shared.geometry import F64, invert

QUATERNION_NORM_TOL = 1e-3  # tf2 warns beyond this; we refuse (a bad quaternion is a bad pose)


class TransformError(LookupError):
    """A lookup between frames that are unknown or not connected; the message names them."""


def transform_from_ros(translation: Sequence[float], rotation_xyzw: Sequence[float]) -> F64:
    """``T_parent_child`` (4, 4) from a geometry_msgs/Transform's translation and quaternion (x, y, z, w).

    Raises ValueError for non-finite values or a quaternion whose norm is not 1 (within 1e-3).
    """
    values = [*translation, *rotation_xyzw]
    if len(values) != 7 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"transform holds a non-finite value: {values}")
    x, y, z, w = rotation_xyzw
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise ValueError(f"rotation quaternion has norm {norm:.6f}, not 1")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    T = np.eye(4)
    T[:3, :3] = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )
    T[:3, 3] = translation
    return T


def frame_name(frame_id: str) -> str:
    """tf2 frame ids carry no leading slash (ROS 1 habit); accept one."""
    return frame_id.lstrip("/")


@dataclass(frozen=True)
class Edge:
    parent: str
    T_parent_child: F64
    stamp_ns: int
    static: bool


@dataclass(frozen=True)
class Lookup:
    """``T_target_source`` and the stamps (ns) of the dynamic edges composed into it (empty: all static)."""

    T: F64
    dynamic_stamps_ns: tuple[int, ...]


class TransformBuffer:
    """Frame tree keyed by child frame (tf gives every frame one parent); thread-safe."""

    def __init__(self) -> None:
        self._edges: dict[str, Edge] = {}
        self._lock = threading.Lock()

    def set_transform(self, parent: str, child: str, T_parent_child: F64, stamp_ns: int, static: bool) -> bool:
        """Store one edge; returns False when it was ignored.

        Ignored: a dynamic edge older than the stored one (out of order), or a dynamic edge for a child
        that a static edge already places (tf2 treats that as a configuration error too).
        Raises ValueError for an edge from a frame to itself.
        """
        parent, child = frame_name(parent), frame_name(child)
        if not parent or not child or parent == child:
            raise ValueError(f"edge {parent!r} -> {child!r} is not between two distinct named frames")
        with self._lock:
            old = self._edges.get(child)
            if old is not None and not static and (old.static or stamp_ns < old.stamp_ns):
                return False
            self._edges[child] = Edge(parent, np.asarray(T_parent_child, dtype=np.float64), stamp_ns, static)
        return True

    def frames(self) -> set[str]:
        with self._lock:
            return set(self._edges) | {e.parent for e in self._edges.values()}

    def lookup(self, target: str, source: str) -> Lookup:
        """``T_target_source``: maps points in ``source`` into ``target``. Raises TransformError."""
        target, source = frame_name(target), frame_name(source)
        with self._lock:
            known = set(self._edges) | {e.parent for e in self._edges.values()}
            for frame in (target, source):
                if frame not in known:
                    raise TransformError(f"unknown frame {frame!r} (known: {', '.join(sorted(known)) or 'none yet'})")
            up_source = self._chain(source)  # frame -> (T_frame_source, dynamic stamps on the way)
            T_anc_target, frame = np.eye(4), target
            stamps: list[int] = []
            for _ in range(len(self._edges) + 1):
                if frame in up_source:
                    T_anc_source, source_stamps = up_source[frame]
                    return Lookup(invert(T_anc_target) @ T_anc_source, (*stamps, *source_stamps))
                edge = self._edges.get(frame)
                if edge is None:
                    break
                T_anc_target = edge.T_parent_child @ T_anc_target
                if not edge.static:
                    stamps.append(edge.stamp_ns)
                frame = edge.parent
        raise TransformError(f"frames {target!r} and {source!r} are not connected (two separate trees)")

    def _chain(self, frame: str) -> dict[str, tuple[F64, tuple[int, ...]]]:
        """Every ancestor of ``frame`` (itself included) with ``T_ancestor_frame``; caller holds the lock."""
        out: dict[str, tuple[F64, tuple[int, ...]]] = {frame: (np.eye(4), ())}
        T = np.eye(4)
        stamps: tuple[int, ...] = ()
        while (edge := self._edges.get(frame)) is not None:
            T = edge.T_parent_child @ T
            stamps = stamps if edge.static else (*stamps, edge.stamp_ns)
            frame = edge.parent
            if frame in out:
                raise TransformError(f"the frame tree has a loop through {frame!r}")
            out[frame] = (T, stamps)
        return out
