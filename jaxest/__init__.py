"""jaxest: differentiable, batched EKF state estimation for biped robot logs.

Importing this package enables float64 in JAX for the whole process (see ``jaxest._config``).
The one-call functions load their modules on first use:

* :func:`convert` (:func:`jaxest.bags.convert`): a ROS bag into a LOG_FORMAT.md log;
* :func:`filter_log` (:func:`jaxest.pipeline.filter_log`): a log to its estimate;
* :func:`load_estimate` (:func:`jaxest.tables.load_estimate`): an estimate file as a DataFrame.
"""

import logging as _logging

from jaxest import _config  # noqa: F401  (must run before anything creates arrays)

# the command line's warnings and errors also go to the "jaxest" logger; without a handler of
# the application's, they would reach logging's last resort and stderr a second time
_logging.getLogger("jaxest").addHandler(_logging.NullHandler())

__version__ = "0.1.0"

_LAZY = {"convert": ("jaxest.bags", "convert"), "filter_log": ("jaxest.pipeline", "filter_log"),
         "load_estimate": ("jaxest.tables", "load_estimate")}
__all__ = ["__version__", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'jaxest' has no attribute {name!r}")
