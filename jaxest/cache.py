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

Stored programs. JAX's cache skips XLA's compilation but not the tracing that computes its
key, and tracing the default estimator's filter takes longer than loading its compiled code.
:func:`stored_program` therefore also keeps the traced program itself (a serialised
``jax.export`` module, in the cache folder's ``programs/``), keyed by the jaxest source, the
jax version, the backend and the arguments' shapes, so that a later process neither traces
nor compiles it. A file that cannot be read is rebuilt; files are written whole (a temporary
file renamed into place), so processes sharing the folder never see half a program. The
programs a fresh install runs first also ship with the source, traced ahead
(:data:`SHIPPED`, :mod:`jaxest.shipped`): a program missing from the folder is looked up
there before it is traced.
"""

from __future__ import annotations

import functools
import hashlib
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, NamedTuple, cast

MAX_BYTES = 4 * 2**30
"""Size limit of the cache folder [bytes]; the least recently used entries are evicted."""

MIN_COMPILE_SECONDS = 0.0
"""Programs that compile faster than this [s] are not stored. 0: every program is, also the
~165 small ones of a filter run's preprocessing and bookkeeping (about 40 ms to compile, a few
to load; storing them took a warm ``jaxest filter`` from 24 s to 17 s)."""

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


def repair(folder: Path) -> list[str]:
    """Give every entry of a cache folder that lacks its access-time file one (marking it
    least recently used), and return those entries' names.

    jax writes an entry's program, then its access time; a process stopped between the two
    (Ctrl-C, a kill) leaves a program without one, and from then on every later write to the
    folder fails while jax sizes the folder (one warning per program, nothing stored).
    """
    repaired = []
    for entry in Path(folder).glob("*-cache"):
        atime = entry.with_name(entry.name.removesuffix("-cache") + "-atime")
        if not atime.exists():
            atime.write_bytes((0).to_bytes(8, "little"))
            repaired.append(entry.name)
    return repaired


def enable_compilation_cache(folder: str | os.PathLike | None = None) -> Path | None:
    """Turn JAX's persistent compilation cache on in ``folder`` (default :func:`cache_dir`)
    and return the folder, or None when it is turned off. Call it before the first
    compilation; it changes process-wide jax settings."""
    import jax

    path = Path(folder).expanduser() if folder is not None else cache_dir()
    if path is None:
        return None
    path.mkdir(parents=True, exist_ok=True)
    repair(path)
    global _programs
    _programs = path / "programs"
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return path


MAX_PROGRAMS = 64
"""Stored programs kept (the most recently written); older ones are deleted."""

SHIPPED = Path(__file__).resolve().parent / "shipped_programs"
"""Stored programs traced ahead and shipped with jaxest's source (:mod:`jaxest.shipped`
writes them), read where the cache folder lacks one. Their names hold the source's digest,
so a program traced from other code is never used."""

_programs: Path | None = None
_loaded: dict[str, Program] = {}


def programs_dir() -> Path | None:
    """Where :func:`stored_program` keeps programs: ``programs/`` in the folder that
    :func:`enable_compilation_cache` turned on, or None (nothing stored) before it is called
    or when the cache is off."""
    return _programs


def environment() -> dict[str, Any]:
    """What a stored program depends on besides jaxest's source and its arguments: the jax
    and jaxlib versions, float64, the backend and the device kind."""
    import jax
    import jax.lib  # jax.lib.__version__: the jaxlib that jax runs on

    device = jax.devices()[0]
    x64 = cast(Any, jax.config).jax_enable_x64  # a config option: not in jax's stubs
    return {"jax": jax.__version__, "jaxlib": jax.lib.__version__, "x64": bool(x64),
            "platform": device.platform, "device_kind": device.device_kind}


@functools.lru_cache(maxsize=1)
def _environment() -> str:
    """:func:`environment` and a digest of the jaxest source, as one string."""
    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        digest.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
    return "|".join([digest.hexdigest(), *map(str, environment().values())])


def _write_whole(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o644)  # as readable as jax's own entries (mkstemp makes it 0600)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    stored = sorted(path.parent.glob("*.jaxprogram"), key=lambda p: p.stat().st_mtime)
    for old in stored[:-MAX_PROGRAMS]:
        old.unlink(missing_ok=True)


def committed(tree):
    """``tree``'s arrays placed on (committed to) the default device. A jit program compiled
    for uncommitted arguments (numpy arrays, a first call) is another program than the one for
    committed ones (a previous call's outputs): without this, a loop that feeds a program its
    own outputs compiles it twice."""
    import jax

    return jax.device_put(tree, jax.devices()[0])


class Program(NamedTuple):
    """A compiled program as two functions of the same arguments: ``call(*args)`` runs it
    (also ``program(*args)``), ``lower(*args).compile()`` compiles it ahead, and the later
    calls use that compilation."""

    call: Callable[..., tuple]
    lower: Callable[..., Any]

    def __call__(self, *args):
        return self.call(*args)


def _flat(args: tuple) -> tuple[list, Any, str]:
    """``args``' leaves on the device, their tree structure, and their dtypes and shapes as
    one string (part of a program's name)."""
    import jax

    leaves, treedef = jax.tree_util.tree_flatten(args)
    leaves = jax.device_put(leaves)  # not jnp.asarray, which compiles a program per leaf
    return leaves, treedef, ";".join(f"{a.dtype}{a.shape}" for a in leaves)


def program_name(args: tuple, key: str) -> str:
    """The name (a file's stem) :func:`stored_program` gives a program with ``key`` for
    arguments shaped as ``args``, in this environment (jaxest's source, the jax version, the
    backend)."""
    _, treedef, shapes = _flat(args)
    return hashlib.sha256("\n".join([key, str(treedef), shapes, _environment()])
                          .encode()).hexdigest()[:40]


def export_program(fn: Callable[..., tuple], args: tuple) -> bytearray:
    """``fn`` traced and lowered for arguments shaped as ``args``, serialised (the bytes of a
    stored program: a ``jax.export`` module of the flattened arguments)."""
    import jax

    leaves, treedef, _ = _flat(args)

    def flat(*xs):
        return tuple(fn(*jax.tree_util.tree_unflatten(treedef, xs)))

    specs = [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in leaves]
    return jax.export.export(jax.jit(flat))(*specs).serialize()


def _read_program(path: Path):
    import jax

    if not path.is_file():
        return None
    try:
        return jax.export.deserialize(bytearray(path.read_bytes()))
    except Exception:  # noqa: BLE001  (truncated or foreign: build it again)
        return None


def stored_program(fn: Callable[..., tuple], args: tuple, key: str) -> Program | None:
    """``fn`` as a program stored on disk (see the module docstring), or None when no
    folder is turned on (:func:`programs_dir`).

    fn: a pure function of array pytrees returning a flat tuple of arrays, whose every static
    choice is named by ``key`` (e.g. the estimator's configuration; fn's closure is not
    inspected). args: example arguments (shapes and dtypes are part of the key, values are
    not). Returns a :class:`Program` for arguments of the same structure and shapes, giving
    ``fn(*args)``'s numbers (a tuple of arrays): the cache folder's stored program where it
    has one, else the one shipped with jaxest (:data:`SHIPPED`), else a new one that is stored
    in the folder for the next process.
    """
    import jax

    if _programs is None:
        return None
    name = program_name(args, key)
    if name in _loaded:
        return _loaded[name]
    treedef = jax.tree_util.tree_structure(args)
    path = _programs / f"{name}.jaxprogram"
    exported = _read_program(path)
    if exported is None:
        exported = _read_program(SHIPPED / path.name)
    if exported is None:
        blob = export_program(fn, args)
        # run what the next process will load: the same module, hence the same XLA cache key
        exported = jax.export.deserialize(blob)
        try:
            _write_whole(path, bytes(blob))
        except OSError:  # an unwritable folder costs the next run time, not this one
            pass
    call = jax.jit(exported.call)

    def flat_args(a):
        xs, td = jax.tree_util.tree_flatten(committed(a))
        if td != treedef:
            raise ValueError(f"stored program {key!r}: arguments of another structure")
        return xs

    program = Program(lambda *a: call(*flat_args(a)), lambda *a: call.lower(*flat_args(a)))
    _loaded[name] = program
    return program
