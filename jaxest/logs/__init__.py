"""jaxest.logs: files in and out, with no estimator in them (the "logs" layer).

One module per concern, each importing the others directly:

* :mod:`~jaxest.logs.errors`: :class:`LogFormatError` and the text that names file, topic,
  message and field;
* :mod:`~jaxest.logs.topics`: the contract's topics (schema names, fields, ROS 2 types);
* :mod:`~jaxest.logs.mcap_scan`: MCAP framing, chunks, one pass over a file;
* :mod:`~jaxest.logs.decode`: JSON and CDR messages into column blocks, value checks;
* :mod:`~jaxest.logs.align`: topics onto the plan's steps, plausibility limits, dropouts;
* :mod:`~jaxest.logs.read`: :class:`Log`, :class:`Truth`, :func:`read_log`,
  :func:`read_topics`;
* :mod:`~jaxest.logs.write`: :func:`write_log`, :func:`write_estimate`,
  :func:`open_estimate`;
  :mod:`~jaxest.logs.atomic`: :func:`atomic_path`, :func:`write_json`;
* :mod:`~jaxest.logs.mcap_writer` (the MCAP records), :mod:`~jaxest.logs.cdr` (ROS 2
  messages), :mod:`~jaxest.logs.bags` and :mod:`~jaxest.logs.bag_io` (ROS bags in),
  :mod:`~jaxest.logs.foxglove` (Foxglove topics), :mod:`~jaxest.logs.tuned` (the
  tuned-parameter file).

The public import paths stay ``jaxest.io``, ``jaxest.bags``, ``jaxest.tuned`` and
``jaxest.foxglove`` (modules that re-export these); this package re-exports the log
reader's and writer's public names.
"""

from jaxest.logs.align import DROPOUT_S, PLAN_GAP_FACTOR, PLAN_LIMITS, SENSOR_LIMITS
from jaxest.logs.atomic import atomic_path, write_json
from jaxest.logs.errors import LogFormatError
from jaxest.logs.read import Log, Truth, read_log, read_topics
from jaxest.logs.write import EstimateFile, open_estimate, write_estimate, write_log

__all__ = [
    "DROPOUT_S",
    "EstimateFile",
    "Log",
    "LogFormatError",
    "PLAN_GAP_FACTOR",
    "PLAN_LIMITS",
    "SENSOR_LIMITS",
    "Truth",
    "atomic_path",
    "open_estimate",
    "read_log",
    "read_topics",
    "write_estimate",
    "write_json",
    "write_log",
]
