"""Test-wide setup.

Importing jaxest first enables float64 for every test module. After each module the
compiled programs are dropped (``jax.clear_caches``): one process compiles several hundred
XLA programs over the suite, and keeping them all loaded ran the process into segmentation
faults inside XLA's compiler late in the run.

The suite shares JAX's persistent compilation cache between its processes: the pytest
workers, the notebook kernels and the command-line processes that ``test_cli_as_typed``
starts compile many of the same programs (the default estimator's filter above all, ~50 s
each time). The cache lives in ``.pytest_cache/jax-compilation-cache`` (set
``JAX_COMPILATION_CACHE_DIR`` to use another); entries are keyed by the program and the
jax version, so a stale one is never used.
"""

import gc
import os
import sys
from pathlib import Path

# studies/ (research scripts beside the packages, not installed) is imported from the root
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(
    Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax-compilation-cache"))
# a size limit makes jax lock the folder around reads and writes (jaxest.cache.MAX_BYTES)
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(4 * 2**30))

import jax  # noqa: E402  (after the cache directory is set: jax reads it at import)
import pytest  # noqa: E402

import jaxest  # noqa: E402, F401
from jaxest import cache as _cache  # noqa: E402

# entries a stopped run left half-written
if Path(os.environ["JAX_COMPILATION_CACHE_DIR"]).is_dir():
    _cache.repair(Path(os.environ["JAX_COMPILATION_CACHE_DIR"]))


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    yield
    jax.clear_caches()
    gc.collect()


@pytest.fixture(scope="session")
def jaxest_cli():
    """``jaxest_cli(*args, cwd=..., extra_env=None)``: run the installed ``jaxest`` entry
    point in a new process as a shell would (the environment's JAXEST_* settings removed,
    ``extra_env`` added), require exit 0, and return the completed process (``stdout``,
    ``stderr``)."""
    import shutil
    import subprocess
    import sys

    exe = shutil.which("jaxest", path=str(Path(sys.executable).parent)) or shutil.which("jaxest")
    assert exe, "the jaxest entry point is not installed (pip install -e .)"
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAXEST_")}

    def run(*args, cwd, timeout=900, extra_env=None):
        r = subprocess.run([exe, *map(str, args)], cwd=cwd, env={**env, **(extra_env or {})},
                           capture_output=True, text=True, timeout=timeout)
        assert r.returncode == 0, (f"jaxest {' '.join(map(str, args))}: exit {r.returncode}\n"
                                   f"stdout:\n{r.stdout}\nstderr:\n{r.stderr}")
        return r

    return run
