"""The persistent compilation cache (jaxest.cache): where it lives, how it is turned off, and
that the command line stores its programs there and finds them again in the next process
(``off`` is checked on :func:`jaxest.cache.cache_dir`, which the command line obeys). The
first ``jaxest demo-core`` is also that command's run as typed (test_cli_as_typed.py)."""

import os
from pathlib import Path

import pytest

from jaxest import cache

ROOT = Path(__file__).resolve().parents[1]


def test_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXEST_CACHE_DIR", str(tmp_path / "c"))
    assert cache.cache_dir() == tmp_path / "c"
    for off in ("off", "0", "", "None"):
        monkeypatch.setenv("JAXEST_CACHE_DIR", off)
        assert cache.cache_dir() is None
    monkeypatch.delenv("JAXEST_CACHE_DIR")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "j"))
    assert cache.cache_dir() == tmp_path / "j"  # jax's own setting wins
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_dir() == tmp_path / "xdg" / "jaxest" / "xla"


def test_an_entry_left_without_its_access_time_is_repaired(tmp_path):
    (tmp_path / "jit_f-1-cache").write_bytes(b"x")  # a process stopped between two writes
    (tmp_path / "jit_g-2-cache").write_bytes(b"y")
    (tmp_path / "jit_g-2-atime").write_bytes((5).to_bytes(8, "little"))
    assert cache.repair(tmp_path) == ["jit_f-1-cache"]
    assert (tmp_path / "jit_f-1-atime").read_bytes() == bytes(8)  # least recently used
    assert (tmp_path / "jit_g-2-atime").read_bytes() == (5).to_bytes(8, "little")
    assert cache.repair(tmp_path) == []


def test_the_command_line_compiles_once_per_machine(tmp_path, jaxest_cli):
    folder = tmp_path / "cache"
    env = {"JAXEST_CACHE_DIR": str(folder)}

    def used():  # entry -> when it was last written or read (jax's LRU bookkeeping)
        return {p.name: int.from_bytes(p.read_bytes(), "little")
                for p in Path(folder).glob("*-atime")}

    r = jaxest_cli("demo-core", cwd=tmp_path, extra_env=env)  # as typed, its defaults
    assert "plot written" in r.stdout and (tmp_path / "demo_core.png").exists()
    first = used()
    assert any(k.startswith("jit_") for k in first), "the command stored no compiled program"
    jaxest_cli("demo-core", "-o", "b.png", cwd=tmp_path, extra_env=env)
    again = used()
    # the second process read every program the first one stored instead of compiling it
    assert all(again[k] > first[k] for k in first)


def _fresh_store(monkeypatch, folder):
    """Stored programs in ``folder``, as a new process that has turned the cache on sees
    them (no program loaded yet); jax's own settings are left alone."""
    monkeypatch.setattr(cache, "_programs", folder)
    monkeypatch.setattr(cache, "_loaded", {})


def test_a_stored_program_is_traced_once_per_machine(monkeypatch, tmp_path):
    import jax.numpy as jnp
    import numpy as np

    traced = []

    def fn(params, x):  # pytree arguments, a flat tuple out
        traced.append(x.shape)
        return params["a"] * jnp.sin(x), jnp.sum(x) + params["b"]

    args = ({"a": jnp.asarray(2.0), "b": jnp.arange(3.0)}, jnp.linspace(0.0, 1.0, 5))
    want = fn(*args)
    monkeypatch.setattr(cache, "_programs", None)
    assert cache.stored_program(fn, args, key="t") is None  # cache off: nothing stored

    _fresh_store(monkeypatch, tmp_path / "programs")
    got = cache.stored_program(fn, args, key="t")(*args)
    files = list((tmp_path / "programs").glob("*.jaxprogram"))
    assert len(files) == 1 and len(traced) == 2
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)

    _fresh_store(monkeypatch, tmp_path / "programs")  # the next process: loads, no tracing
    run = cache.stored_program(fn, args, key="t")
    other = ({"a": jnp.asarray(-1.0), "b": jnp.ones(3)}, jnp.linspace(2.0, 3.0, 5))
    for g, w in zip(run(*other), fn(*other)):  # new values, same shapes
        np.testing.assert_array_equal(g, w)
    assert len(traced) == 3  # only the reference call above traced fn

    # another key or other shapes are other programs; a damaged file is built again
    cache.stored_program(fn, args, key="u")
    cache.stored_program(fn, (args[0], jnp.zeros(7)), key="t")
    assert len(list((tmp_path / "programs").glob("*.jaxprogram"))) == 3
    files[0].write_bytes(b"not a program")
    _fresh_store(monkeypatch, tmp_path / "programs")
    got = cache.stored_program(fn, args, key="t")(*args)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
    assert files[0].read_bytes() != b"not a program"
    assert not list((tmp_path / "programs").glob(".tmp-*"))  # written whole, renamed


def test_a_shipped_program_is_read_before_tracing(monkeypatch, tmp_path):
    """A program missing from the cache folder is read from the programs shipped with the
    source (:data:`jaxest.cache.SHIPPED`) instead of traced, and nothing is written; one
    the shipped folder lacks, or cannot read, is traced and stored in the cache folder."""
    import jax.numpy as jnp
    import numpy as np

    traced = []

    def fn(x):
        traced.append(1)
        return (jnp.cos(x) * 3.0,)

    args = (jnp.linspace(0.0, 1.0, 4),)
    ship = tmp_path / "shipped"
    ship.mkdir()
    name = cache.program_name(args, "s")
    (ship / f"{name}.jaxprogram").write_bytes(bytes(cache.export_program(fn, args)))
    assert len(traced) == 1
    monkeypatch.setattr(cache, "SHIPPED", ship)
    _fresh_store(monkeypatch, tmp_path / "programs")
    other = (jnp.linspace(-2.0, 5.0, 4),)
    np.testing.assert_array_equal(cache.stored_program(fn, args, key="s")(*other)[0],
                                  jnp.cos(other[0]) * 3.0)
    assert len(traced) == 1 and not (tmp_path / "programs").exists()
    (ship / f"{name}.jaxprogram").write_bytes(b"damaged")
    _fresh_store(monkeypatch, tmp_path / "programs")
    cache.stored_program(fn, args, key="s")
    assert len(traced) == 2
    assert [p.name for p in (tmp_path / "programs").iterdir()] == [f"{name}.jaxprogram"]


def test_the_shipped_programs_are_current_and_read_without_tracing(monkeypatch, tmp_path):
    """Every program a fresh install's first commands run (:func:`jaxest.shipped.specs`) is
    shipped for this source, and a process with an empty cache folder reads it: nothing is
    traced or written. Fails after a change to jaxest's source until ``python -m
    jaxest.shipped`` has traced them again."""
    import json

    from jaxest import shipped

    manifest = json.loads((cache.SHIPPED / shipped.MANIFEST).read_text())
    if manifest["environment"] != cache.environment():
        pytest.skip(f"the shipped programs are for {manifest['environment']}, not "
                    f"{cache.environment()}: unused here (a first run traces its programs)")
    problems = shipped.stale()
    assert not problems, ("the shipped programs are stale; run `python -m jaxest.shipped`:\n"
                          + "\n".join(problems))
    assert set(manifest["programs"]) == {p.name for p in cache.SHIPPED.glob("*.jaxprogram")}

    def traced(fn, args):
        raise AssertionError("traced a shipped program")

    monkeypatch.setattr(cache, "export_program", traced)
    _fresh_store(monkeypatch, tmp_path / "programs")
    for spec in shipped.specs():
        assert cache.stored_program(spec.fn, spec.args, key=spec.key) is not None, spec.what
    assert not (tmp_path / "programs").exists()


@pytest.mark.skipif(
    not os.environ.get("JAXEST_SLOW_TESTS"),
    reason="~70 s of compilation (the simulator twice); set JAXEST_SLOW_TESTS=1. By default "
    "the stored simulator runs in test_cli_as_typed's `jaxest demo`")
def test_the_simulator_runs_from_its_stored_program(monkeypatch, tmp_path):
    """``simulate_scenario`` (what ``jaxest simulate`` and ``jaxest demo`` run) uses a
    stored program when the cache is on, with the numbers of the jit-compiled simulator."""
    import jax
    import numpy as np

    from jaxest.sim import simulate as sim

    monkeypatch.setattr(cache, "_programs", None)
    want = sim.simulate_scenario("walk", 0, 0.4)
    _fresh_store(monkeypatch, tmp_path / "programs")
    got = sim.simulate_scenario("walk", 0, 0.4)
    assert len(list((tmp_path / "programs").glob("*.jaxprogram"))) == 1
    assert isinstance(got, sim.SimLog)
    for g, w in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        np.testing.assert_array_equal(g, w)


def test_the_truth_references_com_runs_from_its_stored_program(monkeypatch, tmp_path):
    """The reference beside a log's truth (``jaxest filter``/``evaluate`` of a sample log)
    takes its COM from a stored program: a later process neither traces nor lowers it, and
    the numbers are the jitted program's."""
    import numpy as np

    from jaxest import evaluation, io

    log = io.read_log(ROOT / "data" / "walk.mcap", read_ft=False)
    monkeypatch.setattr(cache, "_programs", None)
    want = evaluation.reference(log)
    _fresh_store(monkeypatch, tmp_path / "programs")
    evaluation.reference(log)
    assert len(list((tmp_path / "programs").glob("*.jaxprogram"))) == 1

    def traced(*a, **k):
        raise AssertionError("traced again in a later process")

    _fresh_store(monkeypatch, tmp_path / "programs")  # the next process: loads it
    monkeypatch.setattr(cache, "export_program", traced)
    got = evaluation.reference(log)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
