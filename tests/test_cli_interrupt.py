"""Ctrl-C stops ``jaxest filter`` at once, also while XLA compiles (a real process, a real
SIGINT): exit code 130, the message on stderr, no partial or temporary file. A module of its
own, so that the test workers share the load (the process runs for about 20 s).

The signal is sent one second into the XLA compilation of the filter program (17 s on a
2-core machine), found by jax's own compile log (``JAX_LOG_COMPILES``): the stored
program's ``jit(call)`` is lowered to MLIR, then XLA compiles it. Before the fix, the
signal took effect only when that compilation ended, and the process then died of SIGSEGV
in the interpreter's shutdown instead of exiting with 130."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from importlib.metadata import version
from pathlib import Path

from jaxest import pipeline

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"
XLA_STARTS = b"MLIR module conversion jit(call)"  # the filter's stored program, then XLA


def _env(tmp_path: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAXEST_")}
    # an empty cache: the filter must compile (~30 s), so the signal lands inside XLA
    env["JAXEST_CACHE_DIR"] = str(tmp_path / "cache")
    env["JAX_LOG_COMPILES"] = "1"  # "Finished jaxpr to MLIR module conversion jit(call)"
    return env


# `python -m jaxest.cli ARGS` with SIGINT's default action, as in a terminal's foreground job:
# a shell's background job (pytest started with &) ignores SIGINT, and its children inherit
# that. Through exec rather than Popen's preexec_fn, which forks this multithreaded process.
JAXEST_WITH_SIGINT = [sys.executable, "-c", (
    "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
    "os.execv(sys.executable, [sys.executable, '-m', 'jaxest.cli', *sys.argv[1:]])")]


def test_version_as_typed():
    exe = Path(sys.executable).parent / "jaxest"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "jaxest.cli"]
    r = subprocess.run([*cmd, "--version"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == version("jaxest"), r


def test_ctrl_c_while_compiling_exits_130_at_once_and_leaves_no_partial_file(tmp_path):
    out = tmp_path / "out"
    stdout, stderr = tmp_path / "stdout.txt", tmp_path / "stderr.txt"
    with open(stdout, "wb") as so, open(stderr, "wb") as se:
        proc = subprocess.Popen(
            [*JAXEST_WITH_SIGINT, "filter", str(DATA / "walk.mcap"), str(DATA / "curve.mcap"),
             "-o", str(out), "--report", str(out / "report.json")],
            cwd=tmp_path, env=_env(tmp_path), stdout=so, stderr=se)
        try:
            deadline = time.monotonic() + 300
            while XLA_STARTS not in stderr.read_bytes():
                assert proc.poll() is None, (stdout.read_text(), stderr.read_text())
                assert time.monotonic() < deadline, "the filter never started compiling"
                time.sleep(0.05)
            time.sleep(1.0)  # inside XLA's compilation
            assert proc.poll() is None, "it finished before the signal: nothing was tested"
            sent = time.monotonic()
            proc.send_signal(signal.SIGINT)
            code = proc.wait(timeout=30)
            took = time.monotonic() - sent
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    err = stderr.read_text()
    assert code == 130, (code, err)
    # a behaviour, not a benchmark: the fix exits after its 1 s grace (about 1.1 s measured
    # on a pty); before it, the signal waited for the compilation's end (17 s). The bound
    # leaves room for a loaded machine.
    assert took < 10.0, f"{took:.1f} s from SIGINT to exit"
    assert "interrupted: the outputs written so far are complete" in err
    assert "rerun the same command" not in stdout.read_text(errors="replace")
    left = sorted(p.name for p in out.rglob("*")) if out.exists() else []
    assert not [n for n in left if n.endswith(".tmp") or "tmp" in n], left
    for p in out.glob("*.mcap"):  # whatever was written is complete
        assert "/estimate" in pipeline.read_topics(p, ["/estimate"])
