"""Building the :class:`~jaxest.core.types.Steps` a filter scans over, and batching them."""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxest.core.types import Array, PyTree, Steps


def make_steps(
    z: Array,
    *,
    mask: Array | None = None,
    u: PyTree = None,
    t: Array | None = None,
    dt: Array | float | None = None,
) -> Steps:
    """Assemble :class:`Steps` from arrays with a leading time axis T.

    z: (T, m). mask: (T, m) bool, default ``isfinite(z)``. u: input PyTree with leading axis
    T, default an empty (T, 0) array. t: (T,) step times [s]; dt: (T,) or scalar interval
    lengths [s]. Given only ``t``, ``dt = diff(t)`` with the first interval equal to the
    second; given only ``dt``, ``t = cumsum(dt)``; given neither, ``dt = 1``.
    """
    z = jnp.asarray(z)
    T = z.shape[0]
    mask = jnp.isfinite(z) if mask is None else jnp.asarray(mask, dtype=bool)
    if u is None:
        u = jnp.zeros((T, 0), dtype=z.dtype)
    if t is None:
        dt = jnp.broadcast_to(jnp.asarray(1.0 if dt is None else dt, z.dtype), (T,))
        t = jnp.cumsum(dt)
    else:
        t = jnp.asarray(t, z.dtype)
        if dt is None:
            d = jnp.diff(t)
            dt = jnp.concatenate([d[:1], d]) if T > 1 else jnp.ones((T,), z.dtype)
        dt = jnp.broadcast_to(jnp.asarray(dt, z.dtype), (T,))
    return Steps(z=z, mask=mask, u=u, t=t, dt=dt)


def sample_and_hold(steps: Steps) -> Steps:
    """The thesis's use of a slow sensor in a fast loop: every component repeats its last
    sample until a new one arrives, and counts as observed from its first sample on.

    This re-uses each sample as if it were new (the thesis's 200 Hz IMU in the 500 Hz loop);
    the default, masking, uses each sample exactly once.
    """
    T = steps.z.shape[0]
    observed = steps.mask & jnp.isfinite(steps.z)
    idx = jnp.where(observed, jnp.arange(T)[:, None], -1)
    last = jax.lax.cummax(idx, axis=0)
    held = jnp.take_along_axis(steps.z, jnp.maximum(last, 0), axis=0)
    return steps._replace(z=held, mask=last >= 0)


def stack_steps(logs: Sequence[Steps], length: int | None = None) -> tuple[Steps, Array]:
    """Stack logs of unequal length into one batch (leading axis B), padding at the end.

    Padded rows repeat the log's last row with every mask False, so they are pure
    predictions that add exactly 0 to the log-likelihood. Returns ``(steps, lengths (B,))``.
    ``length`` pads to a fixed T (e.g. a bucket size) to avoid recompiling per batch.
    Works on the host (concrete arrays, not inside ``jit``).
    """
    batch, lengths = stack_steps_host(logs, length)
    # device_put, not jnp.asarray: the latter runs (and compiles) a program per leaf
    return jax.device_put(batch), jax.device_put(lengths)


def stack_steps_host(logs: Sequence[Steps | StepRows], length: int | None = None
                     ) -> tuple[Steps, np.ndarray]:
    """:func:`stack_steps` as numpy arrays on the host (e.g. to slice chunks from)."""
    lengths = np.array([steps_length(s) for s in logs])
    T = int(lengths.max()) if length is None else int(length)
    if T < lengths.max():
        raise ValueError(f"length={T} is shorter than the longest log ({lengths.max()} steps)")
    return window_steps_host(logs, 0, T), lengths


class StepRows(NamedTuple):
    """A log's :class:`Steps` made on demand, a window of rows at a time: ``rows(s, e)`` gives
    steps ``s .. e`` (numpy, 0 <= s < e <= length). A filter that runs in time chunks
    (:func:`window_steps_host`) then holds one chunk of them instead of the whole log's: on a
    10-minute biped log, 0.3 GB."""

    length: int
    rows: Callable[[int, int], Steps]


def steps_length(steps: Steps | StepRows) -> int:
    """The number of steps T of :class:`Steps` or :class:`StepRows`."""
    return steps.length if isinstance(steps, StepRows) else int(steps.z.shape[0])


def window_steps_host(logs: Sequence[Steps | StepRows], start: int, length: int) -> Steps:
    """Rows ``start .. start + length`` of every log as one batch (B, length, ...) on the
    host (numpy), as :func:`stack_steps` pads them: a row past a log's end repeats its last
    row with every mask False. One time chunk of a batch without the padded copy of whole
    logs, which a 10-minute log would make 400 MB large; a :class:`StepRows` log makes only
    the rows of the window."""
    lengths = np.array([steps_length(s) for s in logs])
    windows = []  # each log's real rows of the window, or its last row past its end
    for s, n in zip(logs, lengths.tolist()):
        a, b = min(start, n - 1), min(start + length, n)
        windows.append(s.rows(a, b) if isinstance(s, StepRows)
                       else jax.tree_util.tree_map(lambda x: x[a:b], s))
    reals = [max(0, min(n - start, length)) for n in lengths.tolist()]

    def stacked(*leaves) -> np.ndarray:  # one copy, on the host: no XLA program per leaf
        first = np.asarray(leaves[0])
        out = np.empty((len(leaves), length) + first.shape[1:], first.dtype)
        for b, (a, real) in enumerate(zip(leaves, reals)):
            a = np.asarray(a)
            out[b, :real] = a[:real]
            out[b, real:] = a[-1]  # the log's last row repeated
        return out

    batch = jax.tree_util.tree_map(stacked, *windows)
    valid = (start + np.arange(length))[None, :] < lengths[:, None]
    return batch._replace(mask=batch.mask & valid[..., None])


def pad_rows_host(tree: PyTree, multiple: int) -> PyTree:
    """Every leaf's leading (time) axis padded on the host (numpy) to a multiple of
    ``multiple`` by repeating its last row: one compiled program then serves every length
    that rounds up to the same block (cut the result back to the real rows)."""
    def pad(a):
        a = np.asarray(a)
        return np.pad(a, [(0, -a.shape[0] % multiple)] + [(0, 0)] * (a.ndim - 1), mode="edge")

    return jax.tree_util.tree_map(pad, tree)


def map_rows_host(program: Callable[[PyTree], PyTree], rows: Callable[[int, int], PyTree],
                  T: int, *, multiple: int = 1024, block: int = 16384) -> PyTree:
    """``program`` (a jitted function of a tree of (n, ...) arrays that maps every row on its
    own) applied to rows ``0 .. T``, on the host in blocks: ``rows(s, e)`` gives the input
    rows ``s .. e`` (numpy), the result is numpy.

    Up to ``block`` rows run as one call padded (:func:`pad_rows_host`) to a multiple of
    ``multiple``, so that lengths rounding to the same size share a compiled program; longer
    inputs run ``block`` rows at a time (the last block padded), so one program serves every
    long input and the memory is the result's plus one block's, not a padded copy of the
    whole input and of the whole result. A result leaf whose rows are all bit-equal comes back
    as a read-only broadcast view of its first row, which holds no memory per row (e.g. the
    zero wrenches of a model that reads none); slice or copy it, never write to it.
    """
    size, run = _row_blocks(program, rows, T, multiple, block)
    slots: list[np.ndarray | None] = []
    treedef = None
    for k in range(-(-T // size) if T else 0):
        leaves, treedef = jax.tree_util.tree_flatten(run(k))
        if not slots:
            slots = [None] * len(leaves)
        slots = [_collect_rows(slot, T, k * size, leaf) for slot, leaf in zip(slots, leaves)]
    assert treedef is not None, "map_rows_host needs T > 0"
    return jax.tree_util.tree_unflatten(treedef, [
        np.broadcast_to(a, (T,) + a.shape[1:]) if a.shape[0] != T else a for a in slots])


def _row_blocks(program: Callable[[PyTree], PyTree], rows: Callable[[int, int], PyTree],
                T: int, multiple: int, block: int) -> tuple[int, Callable[[int], PyTree]]:
    """``(size, run)`` of :func:`map_rows_host` and :func:`map_rows_lazy`: the rows of each
    call, and ``run(k)`` the result's rows of block k (numpy, the padding cut off)."""
    size = block if T > block else -(-T // multiple) * multiple

    def run(k: int) -> PyTree:
        s, e = k * size, min((k + 1) * size, T)
        out = jax.device_get(program(pad_rows_host(rows(s, e), size)))
        return jax.tree_util.tree_map(lambda a: np.asarray(a)[: e - s], out)

    return size, run


def map_rows_lazy(program: Callable[[PyTree], PyTree], rows: Callable[[int, int], PyTree],
                  T: int, *, multiple: int = 1024, block: int = 16384
                  ) -> Callable[[int, int], PyTree]:
    """:func:`map_rows_host` on demand: a function ``(s, e) -> rows s .. e`` of the result
    (numpy, 0 <= s < e <= T), computed in :func:`map_rows_host`'s blocks (the same calls,
    so bit for bit its rows) and holding the last block only, and none once the last row has
    been given: windows that move forward through the rows, as a chunked filter's do,
    compute each block once."""
    size, run = _row_blocks(program, rows, T, multiple, block)
    last: dict[int, PyTree] = {}  # {block index: its rows}

    def block_of(k: int) -> PyTree:
        if k not in last:
            last.clear()
            last[k] = run(k)
        return last[k]

    def window(s: int, e: int) -> PyTree:
        if not 0 <= s < e <= T:
            raise ValueError(f"rows {s} .. {e} of {T}")
        parts = [jax.tree_util.tree_map(lambda a, k=k: a[max(s - k * size, 0):e - k * size],
                                        block_of(k))
                 for k in range(s // size, (e - 1) // size + 1)]
        if e == T:  # the end: a chunked filter is done with the rows
            last.clear()
        if len(parts) == 1:
            return parts[0]
        return jax.tree_util.tree_map(lambda *a: np.concatenate(a), *parts)

    return window


def _collect_rows(slot: np.ndarray | None, T: int, s: int, rows: np.ndarray) -> np.ndarray:
    """One block's rows ``s ..`` of a (T, ...) result: ``slot`` is None before the first
    block, a (1, ...) row that every row so far equals, or the (T, ...) result."""
    if slot is None:
        slot = rows[:1].copy()
    if slot.shape[0] == 1 and T > 1:
        if _rows_equal(rows, slot):
            return slot
        full = np.empty((T,) + rows.shape[1:], rows.dtype)
        full[:s] = slot
        slot = full
    slot[s:s + rows.shape[0]] = rows
    return slot


def _rows_equal(rows: np.ndarray, row: np.ndarray) -> bool:
    """Every row of ``rows`` (n, ...) bit-equal to ``row`` (1, ...) (NaN and -0.0 exactly)."""
    if row.size == 0:
        return True
    n = rows.shape[0]
    bits = np.ascontiguousarray(rows).view(np.uint8).reshape(n, -1)
    return bool((bits == np.ascontiguousarray(row).view(np.uint8).reshape(1, -1)).all())


def pad_batch(tree: PyTree, multiple: int) -> tuple[PyTree, int]:
    """Pad the leading (batch) axis of every leaf to a multiple of ``multiple`` by repeating
    the last entry. Returns ``(padded, B)`` with B the original batch size."""
    B = jax.tree_util.tree_leaves(tree)[0].shape[0]
    pad = -B % multiple
    if pad == 0:
        return tree, B
    idx = jnp.concatenate([jnp.arange(B), jnp.full((pad,), B - 1)])
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a)[idx], tree), B
