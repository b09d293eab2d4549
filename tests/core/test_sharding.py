"""Sharding a batch of logs over several (forced) host devices changes no result."""

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import jax, jax.numpy as jnp, numpy as np
    import jaxest
    from jaxest import examples as ex
    from jaxest.core import batch_filter
    from jaxest.core.sharding import sharded_batch_filter, log_mesh
    assert len(jax.devices()) == 4, jax.devices()
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(0), n=4, m=2, p=1)
    B = 6  # not a multiple of 4: padded to 8, the padding dropped
    keys = jax.random.split(jax.random.PRNGKey(1), B)
    steps = jax.vmap(lambda k: ex.simulate_linear(k, params, noise, prior, 50)[0])(keys)
    init = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (B,) + a.shape), prior)
    ref = jax.jit(batch_filter, static_argnums=0)(ex.LINEAR_MODEL, params, noise, init, steps)
    got = jax.jit(sharded_batch_filter, static_argnums=0)(ex.LINEAR_MODEL, params, noise, init,
                                                          steps)
    assert len(got.filtered.mean.sharding.device_set) == 4
    for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(got)):
        assert a.shape == b.shape, (a.shape, b.shape)
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-14)
    print("OK", got.filtered.mean.sharding)
""")


def test_sharded_batch_filter_on_four_host_devices_equals_one_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "OK" in out.stdout
