"""One definition each of the plan's fields, LOLA's robot and the tuned-parameter file: the
contract's tables live in :mod:`jaxest.schema` (the tuned file in :mod:`jaxest.tuned`), and
every other module takes them from there. A scan of the packages' sources finds no second
definition."""

import ast
from pathlib import Path

from jaxest import io, schema
from jaxest.biped import params
from jaxest.sim import gait

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted([*(ROOT / "jaxest").rglob("*.py"), *(ROOT / "tuning").rglob("*.py")])


def _literal_tuples(path: Path):
    """(name, value) of module-level assignments of a literal tuple/dict of strings."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names = [t.id for t in targets if isinstance(t, ast.Name)]
            if names and isinstance(node.value, (ast.Tuple, ast.Dict)):
                yield names[0], ast.unparse(node.value)


def test_the_plan_fields_are_defined_once():
    plan_names = [n for n, _ in schema.PLAN_FIELDS]
    where = [(p.relative_to(ROOT).as_posix(), name) for p in SOURCES
             for name, text in _literal_tuples(p)
             if sum(f"'{f}'" in text for f in plan_names) >= len(plan_names) // 2]
    # the reader's plausibility limits are a table over the fields, not a definition of them
    assert where == [("jaxest/logs/align.py", "PLAN_LIMITS"),
                     ("jaxest/schema.py", "PLAN_FIELDS")], where
    assert set(io.PLAN_LIMITS) <= set(schema.plan_shapes())
    # and the derived forms agree with it
    assert io.PLAN_FIELDS is schema.PLAN_FIELDS
    assert gait.PLAN_FIELDS == tuple(schema.plan_shapes())
    assert set(io.Log._fields) >= set(schema.plan_shapes())


def test_lola_and_the_tuned_format_are_defined_once():
    texts = {p.relative_to(ROOT).as_posix(): p.read_text(encoding="utf-8") for p in SOURCES}
    assert [p for p, t in texts.items() if "60.885" in t] == ["jaxest/schema.py"]
    assert [p for p, t in texts.items()
            if '"jaxest.tuned_params"' in t] == ["jaxest/logs/tuned.py"]
    assert io.LOLA_ROBOT is schema.LOLA_ROBOT
    assert params.robot_params(schema.LOLA_ROBOT) == params.LOLA


def test_the_schema_is_a_leaf():
    """schema.py imports nothing of jaxest, numpy or jax (every layer may import it)."""
    tree = ast.parse((ROOT / "jaxest" / "schema.py").read_text(encoding="utf-8"))
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
                for a in n.names}
    imported |= {(n.module or "").split(".")[0] for n in ast.walk(tree)
                 if isinstance(n, ast.ImportFrom)}
    assert imported <= {"__future__"}, imported
