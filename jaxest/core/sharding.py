"""A batch of logs filtered across all local devices (``jax.sharding``).

The logs are independent, so the batch axis is split over a one-dimensional device mesh and
every device filters its own share with :func:`jaxest.core.batch_filter` (``jax.shard_map``:
no communication at all). The batch is padded to a multiple of the device count by repeating
its last log; the padded results are dropped.

On one CPU host, ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` (set before JAX is
imported) makes N host devices, each running its share on its own thread: the way to use all
cores, since XLA runs the tiny operations of one filter step on one core. On several hosts,
call ``jax.distributed.initialize()`` in every process first; ``jax.devices()`` then lists the
devices of all hosts and the same call shards over all of them (see the README, "Many devices").
"""

from __future__ import annotations

from typing import Sequence

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxest.core.data import pad_batch  # noqa: F401  (part of this module's API)
from jaxest.core.lanes import batch_filter
from jaxest.core.model import StateSpaceModel
from jaxest.core.types import FilterResult, Gaussian, Noise, PyTree, Steps

AXIS = "logs"


def log_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh named ``"logs"`` over ``devices`` (default: all of ``jax.devices()``)."""
    devs = list(jax.devices() if devices is None else devices)
    return Mesh(devs, (AXIS,))


def shard_batch(tree: PyTree, mesh: Mesh) -> PyTree:
    """Place every leaf with its leading axis split over the mesh (its size must divide)."""
    spec = NamedSharding(mesh, PartitionSpec(AXIS))
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, spec), tree)


def sharded_batch_filter(
    model: StateSpaceModel,
    params: PyTree,
    noise: Noise,
    init: Gaussian,
    steps: Steps,
    *,
    mesh: Mesh | None = None,
) -> FilterResult:
    """:func:`jaxest.core.batch_filter` with the logs split across the devices of ``mesh``.

    init: mean (B, n), cov (B, n, n); steps: leading axes (B, T); params and noise shared
    (replicated on every device). Returns the :class:`FilterResult` with leading axes (B, T),
    sharded over the mesh along B. Equal to ``batch_filter`` on one device.
    """
    mesh = log_mesh() if mesh is None else mesh
    d = mesh.devices.size
    (init, steps), B = pad_batch((init, steps), d)
    init, steps = shard_batch((init, steps), mesh)
    spec = PartitionSpec(AXIS)

    def local(i, s):
        return batch_filter(model, params, noise, i, s)

    run = jax.shard_map(local, mesh=mesh, in_specs=(spec, spec), out_specs=spec)
    out = run(init, steps)
    return jax.tree_util.tree_map(lambda a: a[:B], out) if B % d else out
