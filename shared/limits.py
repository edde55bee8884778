"""Message limits: the most a receiver accepts of one sample, enforced while it is decoded (docs/PROTOCOL.md)."""

from __future__ import annotations

KIB = 1024
MIB = 1024 * KIB

# Per Detections. Perception keeps at most 300 entities (yolo-seg and maskrcnn's max_detections) and
# 100 relations (max_relations), so these leave room without letting one sample fill a map store's memory.
MAX_ENTITIES = 512
MAX_RELATIONS = 4096
# Per entity. A mask covers the camera image: at most 2048 x 2048 pixels in MAX_MASK_RUNS runs (a convex
# blob takes two runs per row it spans); points are the float32 (K, 3) surface sample.
MAX_MASK_PIXELS = 2048 * 2048
MAX_MASK_RUNS = 65536
MAX_POINTS = 256
MAX_POINTS_BYTES = MAX_POINTS * 3 * 4
MAX_ATTRIBUTES = 32  # per entity (perception sends one: colour)
MAX_TIMINGS = 64  # per Detections' timings_ms (perception sends five)

# Per key: the payload bytes a subscriber accepts before it copies or decodes anything.
MAX_FRAME_BYTES = 32 * MIB  # RGBDFrame: 1920x1080 rgb8 + 32FC1 depth is 14.5 MB
MAX_DETECTIONS_BYTES = 4 * MIB  # a 30-entity Detections is about 46 KB
MAX_MAP_BYTES = 64 * MIB  # MapSnapshot replies and the simulator's ground truth
MAX_SMALL_BYTES = 1 * MIB  # robot state, map events and actions (a few hundred bytes each)


class LimitExceeded(ValueError):
    """A sample holds more than a limit above allows (counted and dropped with cause ``over_limit``)."""
