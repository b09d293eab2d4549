"""ROS bags in: convert a recorded rosbag2 (MCAP or SQLite storage) or ROS 1 bag into a
LOG_FORMAT.md log (``jaxest convert BAG -o LOG.mcap --map MAP.toml``).

The implementation lives in :mod:`jaxest.logs.bags` (the map and robot files, the
conversion; the map file's keys are described there) and :mod:`jaxest.logs.bag_io` (reading
a bag's messages, writing a log as a bag); this module keeps the import path
``jaxest.bags`` and re-exports their public names.
"""

from jaxest.logs.bag_io import (
    BAG_FRAMES,
    BAG_TOPICS,
    IMU_TYPE,
    PLAN_TYPE,
    WRENCH_TYPES,
    write_bag,
)
from jaxest.logs.bags import (
    CONTACT_KEYS,
    ROBOT_KEYS,
    BagMap,
    ConvertReport,
    ImuMap,
    MapError,
    WrenchMap,
    convert,
    plan_table,
    read_map,
    read_robot,
)

__all__ = [
    "BAG_FRAMES",
    "BAG_TOPICS",
    "BagMap",
    "CONTACT_KEYS",
    "ConvertReport",
    "IMU_TYPE",
    "ImuMap",
    "MapError",
    "PLAN_TYPE",
    "ROBOT_KEYS",
    "WRENCH_TYPES",
    "WrenchMap",
    "convert",
    "plan_table",
    "read_map",
    "read_robot",
    "write_bag",
]
