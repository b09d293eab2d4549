"""Test-wide setup.

Importing jaxest first enables float64 for every test module. After each module the
compiled programs are dropped (``jax.clear_caches``): one process compiles several hundred
XLA programs over the suite, and keeping them all loaded ran the process into segmentation
faults inside XLA's compiler late in the run.
"""

import gc

import jax
import pytest

import jaxest  # noqa: F401


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    yield
    jax.clear_caches()
    gc.collect()
