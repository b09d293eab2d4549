"""Foxglove-native outputs: the estimate as frames and a pose that Foxglove's 3-D panel draws.

The implementation lives in :mod:`jaxest.logs.foxglove` (the frames and schemas are
described there); this module keeps the import path ``jaxest.foxglove`` and re-exports its
public names.
"""

from jaxest.logs.foxglove import (
    FRAME_TRANSFORMS_SCHEMA,
    FRAMES,
    POSE_IN_FRAME_SCHEMA,
    RATE_HZ,
    Poses,
    Topic,
    poses,
    topics,
    world_yaw,
)

__all__ = [
    "FRAMES",
    "FRAME_TRANSFORMS_SCHEMA",
    "POSE_IN_FRAME_SCHEMA",
    "RATE_HZ",
    "Poses",
    "Topic",
    "poses",
    "topics",
    "world_yaw",
]
