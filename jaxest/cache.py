"""JAX's persistent compilation cache for jaxest: compile a program once per machine.

Almost all of a short run's time is XLA compilation (the default estimator's filter: about
40 s on a 2-core CPU). With the cache on, a compiled program is stored on disk, keyed by the
program, the jax version and the device, and the next process that builds the same program
loads it instead of compiling it again.

The command line turns it on for every command (:func:`enable_compilation_cache`); Python
users and notebooks call that function themselves. Where it lives:

* ``JAXEST_CACHE_DIR=/some/folder``: there;
* ``JAXEST_CACHE_DIR=off`` (or ``0``, ``none``, or empty): no cache;
* otherwise the user's cache folder (``~/.cache/jaxest/xla`` on Linux,
  ``platformdirs.user_cache_dir``), unless ``JAX_COMPILATION_CACHE_DIR`` already names one
  (jax's own setting wins).

Several processes may share one folder: the cache is size-limited
(:data:`MAX_BYTES`, least recently used entries go first), which makes jax take a file lock
(``filelock``) around every read and write, so no process reads an entry another one is
still writing.
"""

from __future__ import annotations

import os
from pathlib import Path

MAX_BYTES = 4 * 2**30
"""Size limit of the cache folder [bytes]; the least recently used entries are evicted."""

MIN_COMPILE_SECONDS = 1.0
"""Programs that compile faster than this [s] are not stored (not worth a disk read)."""

_OFF = ("", "0", "off", "none", "no", "false")


def cache_dir() -> Path | None:
    """The folder :func:`enable_compilation_cache` uses (see the module docstring), or None
    when the cache is turned off."""
    value = os.environ.get("JAXEST_CACHE_DIR")
    if value is not None:
        return None if value.strip().lower() in _OFF else Path(value).expanduser()
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"]).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("jaxest")) / "xla"


def enable_compilation_cache(folder: str | os.PathLike | None = None) -> Path | None:
    """Turn JAX's persistent compilation cache on in ``folder`` (default :func:`cache_dir`)
    and return the folder, or None when it is turned off. Call it before the first
    compilation; it changes process-wide jax settings."""
    import jax

    path = Path(folder).expanduser() if folder is not None else cache_dir()
    if path is None:
        return None
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return path
