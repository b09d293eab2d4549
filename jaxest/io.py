"""Log I/O: read and write the MCAP logs of ``LOG_FORMAT.md`` (the contract with other tools).

The implementation lives in the package :mod:`jaxest.logs`; this module keeps the import
path ``from jaxest import io`` (``io.read_log``, ``io.Log``, ...) and re-exports:

* from :mod:`jaxest.logs.read`: :class:`~jaxest.logs.read.Log` and
  :class:`~jaxest.logs.read.Truth` (arrays with a leading axis T, one entry per ``/plan``
  message, SI units), :func:`~jaxest.logs.read.read_log`,
  :func:`~jaxest.logs.read.read_topics`;
* from :mod:`jaxest.logs.write`: :func:`~jaxest.logs.write.write_log`,
  :func:`~jaxest.logs.write.write_estimate`, :func:`~jaxest.logs.write.open_estimate`; from
  :mod:`jaxest.logs.atomic`: :func:`~jaxest.logs.atomic.atomic_path`,
  :func:`~jaxest.logs.atomic.write_json`;
* from :mod:`jaxest.logs.errors`: :class:`~jaxest.logs.errors.LogFormatError`;
* from :mod:`jaxest.logs.align`: the plausibility limits ``SENSOR_LIMITS``, ``PLAN_LIMITS``
  and the thresholds ``DROPOUT_S`` [s], ``PLAN_GAP_FACTOR``;
* from :mod:`jaxest.schema`: the contract's tables (``PLAN_FIELDS``, ``IMU_FIELDS``, ...,
  ``LOLA_ROBOT``).

This module imports numpy, ``mcap`` and (optionally) ``orjson`` and ``mcap_ros2``; never JAX.
"""

from jaxest.logs.align import DROPOUT_S, PLAN_GAP_FACTOR, PLAN_LIMITS, SENSOR_LIMITS
from jaxest.logs.atomic import atomic_path, write_json
from jaxest.logs.errors import LogFormatError
from jaxest.logs.read import Log, Truth, read_log, read_topics
from jaxest.logs.write import EstimateFile, open_estimate, write_estimate, write_log
from jaxest.schema import (
    CONTACT_ROBOT_KEYS,
    ESTIMATE_FIELDS,
    IMU_FIELDS,
    LOLA_ROBOT,
    PLAN_FIELDS,
    SWITCH_FIELDS,
    TRUTH_FIELDS,
    WRENCH_FIELDS,
    Fields,
)

__all__ = [
    "CONTACT_ROBOT_KEYS",
    "DROPOUT_S",
    "EstimateFile",
    "ESTIMATE_FIELDS",
    "Fields",
    "IMU_FIELDS",
    "LOLA_ROBOT",
    "Log",
    "LogFormatError",
    "PLAN_FIELDS",
    "PLAN_GAP_FACTOR",
    "PLAN_LIMITS",
    "SENSOR_LIMITS",
    "SWITCH_FIELDS",
    "TRUTH_FIELDS",
    "Truth",
    "WRENCH_FIELDS",
    "atomic_path",
    "open_estimate",
    "read_log",
    "read_topics",
    "write_estimate",
    "write_json",
    "write_log",
]
