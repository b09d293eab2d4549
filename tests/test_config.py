"""jaxest._config: float64 and the XLA CPU flag, set once when jaxest is imported."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from jaxest import _config

_PROBE = """
import json, os, sys
if sys.argv[1] == "jax-first":
    import jax.numpy as jnp
    jnp.ones(1).block_until_ready()  # the backend starts before jaxest is imported
import jax, jax.numpy as jnp
import jaxest
y = jax.jit(lambda x: jnp.sin(x) * 2.0)(jnp.arange(3.0))
print(json.dumps({"flags": os.environ.get("XLA_FLAGS"), "dtype": str(y.dtype),
                  "devices": jax.device_count()}))
"""


def _probe(xla_flags: str | None, order: str = "jaxest-first") -> dict:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    out = subprocess.run([sys.executable, "-c", _PROBE, order], env=env, check=True,
                         capture_output=True, text=True, timeout=300).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_importing_jaxest_adds_the_cpu_flag_and_float64():
    got = _probe(None)
    assert got["dtype"] == "float64"
    if _config._jaxlib_minor() is not None and (
            _config.CPU_FLAG_JAXLIB[0] <= _config._jaxlib_minor() <= _config.CPU_FLAG_JAXLIB[1]):
        assert got["flags"] == _config.CPU_FLAG
    else:
        assert got["flags"] is None


def test_a_users_xla_flags_are_kept():
    # the user's own choice of the flag wins
    own = "--xla_cpu_use_fusion_emitters=true"
    assert _probe(own)["flags"] == own
    # other flags stay, and still act
    got = _probe("--xla_force_host_platform_device_count=2")
    assert got["devices"] == 2
    assert got["flags"].split()[0] == "--xla_force_host_platform_device_count=2"


def test_nothing_is_added_once_a_backend_has_started():
    got = _probe(None, order="jax-first")
    assert got["flags"] is None and got["dtype"] == "float64"


@pytest.mark.parametrize("version, added", [((0, 5), False), ((0, 6), True), ((0, 10), True),
                                            ((0, 11), False), ((1, 0), False), (None, False)])
def test_only_jaxlib_versions_known_to_accept_the_flag_get_it(monkeypatch, version, added):
    """XLA aborts the process on a flag it does not know, so an untested jaxlib is left alone."""
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr(_config, "_jaxlib_minor", lambda: version)
    monkeypatch.setattr(_config, "_backend_started", lambda: False)
    assert _config.add_cpu_flag() is added
    assert os.environ.get("XLA_FLAGS") == (_config.CPU_FLAG if added else None)
