"""The persistent compilation cache (jaxest.cache): where it lives, how it is turned off, and
that the command line stores its programs there and finds them again in the next process
(``off`` is checked on :func:`jaxest.cache.cache_dir`, which the command line obeys). The
first ``jaxest demo-core`` is also that command's run as typed (test_cli_as_typed.py)."""

from pathlib import Path

from jaxest import cache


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
    # (it may store more: programs near the 1 s threshold fall on either side of it)
    assert all(again[k] > first[k] for k in first)
