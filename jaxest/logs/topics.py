"""The contract's topics: which schema, fields and Log names each input topic carries.

The field tables themselves are :mod:`jaxest.schema`'s (``PLAN_FIELDS``, ``IMU_FIELDS``, ...:
``(name, k)`` pairs, ``k`` the vector length, 0 for a scalar); this module ties each to its
``LOG_FORMAT.md`` topic, its jsonschema name and the ROS 2 types accepted in its place. The
reader (:mod:`jaxest.logs.read`) and the writer (:mod:`jaxest.logs.write`) both take the
topics from here.

This module imports :mod:`jaxest.schema` only.
"""

from __future__ import annotations

from typing import NamedTuple

from jaxest.schema import IMU_FIELDS, PLAN_FIELDS, TRUTH_FIELDS, WRENCH_FIELDS, Fields


class _Spec(NamedTuple):
    """One contract topic: its JSON schema name, fields, and accepted ROS 2 schema names."""

    topic: str
    schema: str
    fields: Fields
    prefix: str  # prefix of the Log field names ("" for the plan)
    finite_required: bool  # True for /plan (not a sensor): non-finite is an error
    ros_schemas: tuple[str, ...]


_SPECS: dict[str, _Spec] = {
    s.topic: s
    for s in (
        _Spec("/plan", "jaxest.Plan", PLAN_FIELDS, "", True, ()),
        _Spec("/imu", "jaxest.Imu", IMU_FIELDS, "imu_", False, ("sensor_msgs/msg/Imu",)),
        _Spec(
            "/ft/right",
            "jaxest.Wrench",
            WRENCH_FIELDS,
            "ft_right_",
            False,
            ("geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/Wrench"),
        ),
        _Spec(
            "/ft/left",
            "jaxest.Wrench",
            WRENCH_FIELDS,
            "ft_left_",
            False,
            ("geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/Wrench"),
        ),
        _Spec("/truth", "jaxest.Truth", TRUTH_FIELDS, "", False, ()),
    )
}
_SENSOR_TOPICS = ("/imu", "/ft/right", "/ft/left", "/truth")
