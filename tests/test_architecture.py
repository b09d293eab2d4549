"""The package's layers (docs/architecture.md): each module imports only from its own layer
and the layers below it, at the top of the file or inside a function alike, and no two
modules import each other, directly or round a longer loop."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: module -> layer; a module not listed here fails the test (a new module gets a layer)
LAYER_OF = {
    # base: leaves every layer may use (float64 switch, the contract's tables, rotations,
    # the compilation cache)
    "jaxest": "base", "jaxest._config": "base", "jaxest.schema": "base",
    "jaxest.rotations": "base", "jaxest.cache": "base",
    # core: the generic differentiable EKF, nothing of the biped
    **{f"jaxest.core.{m}": "core" for m in (
        "data", "diagnostics", "dsp", "ekf", "health", "lanes", "model", "notch", "parallel",
        "paths", "scan", "sharding", "smallmat", "smoother", "sqrt", "theta", "types")},
    "jaxest.core": "core",
    # model: the thesis's biped model and estimator (and the reference models of the tests)
    **{f"jaxest.biped.{m}": "model" for m in (
        "params", "contact", "kinematics", "dynamics", "imu", "config", "steps", "estimator")},
    "jaxest.biped": "model", "jaxest.examples": "model",
    # sim: the gait generator and the 3-D simulator (the estimator never imports them)
    **{f"jaxest.sim.{m}": "sim" for m in ("gait", "body", "sensors", "simulate")},
    "jaxest.sim": "sim",
    # logs: files in and out, with no estimator in them (the package jaxest.logs, and the
    # modules that keep its public import paths)
    **{f"jaxest.logs.{m}": "logs" for m in (
        "align", "atomic", "bag_io", "bags", "cdr", "decode", "errors", "foxglove", "mcap_scan",
        "mcap_writer", "read", "topics", "tuned", "write")},
    "jaxest.logs": "logs",
    "jaxest.io": "logs", "jaxest.bags": "logs", "jaxest.tuned": "logs",
    "jaxest.foxglove": "logs",
    # app: from logs to estimates, the commands, evaluation and plots
    **{f"jaxest.{m}": "app" for m in (
        "pipeline", "outputs", "batch", "evaluation", "plots", "synthetic", "tables", "shipped",
        "__main__", "cli", "cli.__main__", "cli.common", "cli.interrupt", "cli.commands_filter",
        "cli.commands_sim")},
    # tuning: fitting through the filter (the design's own top-level package)
    **{f"tuning.{m}": "tuning" for m in (
        "biped", "cli", "fit", "linearized", "objectives", "output", "params")},
    "tuning": "tuning",
}
MAY_IMPORT = {
    "base": {"base"},
    "core": {"base", "core"},
    "model": {"base", "core", "model"},
    "sim": {"base", "core", "model", "sim"},
    "logs": {"base", "logs"},
    "app": {"base", "core", "model", "sim", "logs", "app"},
    "tuning": {"base", "core", "model", "sim", "logs", "app", "tuning"},
}
#: the one import of tuning from jaxest: the `jaxest tune` command is tuning's command line
EXCEPTIONS = {("jaxest.cli.commands_filter", "tuning.cli")}
# the packages' __init__ modules: re-exports only
PACKAGES = {"jaxest", "jaxest.core", "jaxest.biped", "jaxest.sim", "jaxest.logs", "tuning"}


def _modules() -> dict[str, Path]:
    out = {}
    for p in [*(ROOT / "jaxest").rglob("*.py"), *(ROOT / "tuning").rglob("*.py")]:
        parts = p.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


def _imports(path: Path, modules) -> set[str]:
    """The project's modules ``path`` imports anywhere in it (``from a import b`` counts as
    ``a.b`` where that is a module)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found |= {f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules
                      else node.module for a in node.names}
    return {m for m in found if m.split(".")[0] in ("jaxest", "tuning")}


def _graph():
    modules = _modules()
    return modules, {m: _imports(p, modules) - {m} for m, p in modules.items()}


def test_every_module_has_a_layer():
    modules, _ = _graph()
    assert sorted(set(modules) - set(LAYER_OF)) == []
    assert sorted(set(LAYER_OF) - set(modules)) == []


def test_no_import_goes_up_a_layer():
    _, graph = _graph()
    bad = [(a, LAYER_OF[a], b, LAYER_OF.get(b)) for a, deps in graph.items() for b in deps
           if LAYER_OF.get(b) not in MAY_IMPORT[LAYER_OF[a]] and (a, b) not in EXCEPTIONS]
    assert bad == [], "imports crossing a layer upward (module, layer, imports, its layer)"


def test_no_import_cycles():
    _, graph = _graph()
    graph = {a: {b for b in deps if b not in PACKAGES} for a, deps in graph.items()
             if a not in PACKAGES}
    state: dict[str, int] = {}  # 1: on the path, 2: done
    cycles = []

    def visit(node, path):
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycles.append(path[path.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert cycles == []


def test_the_check_sees_an_upward_import(tmp_path):
    """The scan finds imports inside functions too (the kind that hid the old cycles)."""
    p = tmp_path / "m.py"
    p.write_text("def f():\n    from jaxest import pipeline\n    import tuning.fit\n")
    assert _imports(p, _modules()) == {"jaxest.pipeline", "tuning.fit"}
