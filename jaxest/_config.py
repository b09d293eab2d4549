"""Process-wide JAX configuration, applied once when :mod:`jaxest` is imported.

float64. jaxest computes in float64 throughout: the biped contact law is stiff (Jacobian
entries of order 1e4 1/s) and covariances span many decades, so float32 loses the
information the filter needs. ``jax_enable_x64`` is a process-wide JAX flag; importing
:mod:`jaxest` (or :mod:`tuning`, which imports it) turns it on before any array is created.
Code that needs float32 elsewhere in the same process must not import jaxest.

XLA's CPU code generator. On jaxlib 0.6-0.10, importing jaxest adds
``--xla_cpu_use_fusion_emitters=false`` to ``XLA_FLAGS``: XLA's CPU backend then emits its
fused loops with its older elemental emitter instead of the MLIR fusion emitters. On the
project's 2-core machine that halves the XLA compile time of every jaxest program (the
default filter 9-11 s → 5-6.5 s, the simulator 18-21 s → 12-13 s) and runs them as fast or
faster; the estimates are bit-identical (docs/performance.md). It only acts when

* ``XLA_FLAGS`` does not name the flag already (set it to ``true`` there to keep XLA's
  default),
* no JAX backend has started yet in this process (XLA reads its flags once, at the start),
* the installed jaxlib is one that knows the flag (0.6 to 0.10): XLA aborts the process on an
  unknown flag, so a newer jaxlib is left alone until it is tested.

GPU and TPU backends ignore the flag.
"""

import os

import jax

jax.config.update("jax_enable_x64", True)

#: the XLA flag jaxest adds, and the jaxlib versions (major, minor) known to accept it
CPU_FLAG = "--xla_cpu_use_fusion_emitters=false"
CPU_FLAG_JAXLIB = ((0, 6), (0, 10))


def _jaxlib_minor() -> tuple[int, int] | None:
    try:
        import jaxlib

        major, minor = jaxlib.__version__.split(".")[:2]
        return int(major), int(minor)
    except (ImportError, ValueError, AttributeError):
        return None


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge

        return xla_bridge.backends_are_initialized()
    except (ImportError, AttributeError):  # a jax without the function: assume it started
        return True


def add_cpu_flag() -> bool:
    """Add :data:`CPU_FLAG` to ``XLA_FLAGS`` where the module docstring says it is safe and
    useful; returns whether it did."""
    flags = os.environ.get("XLA_FLAGS", "")
    version = _jaxlib_minor()
    low, high = CPU_FLAG_JAXLIB
    if ("xla_cpu_use_fusion_emitters" in flags or version is None
            or not low <= version <= high or _backend_started()):
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {CPU_FLAG}".strip()
    return True


add_cpu_flag()
