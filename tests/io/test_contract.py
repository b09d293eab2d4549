"""docs/LOG_FORMAT.md, the contract with other tools, against the code that reads and writes
it: every topic, schema name, field and shape of its tables is the one jaxest.io uses, and the
copy in the repository is the shared contract's text (where that is at hand)."""

import re
from pathlib import Path

import pytest

from jaxest import io
from jaxest.logs import topics

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "LOG_FORMAT.md"


def _section_rows(title: str) -> list[list[str]]:
    """The table rows (cells) under the heading that contains ``title``."""
    text = DOC.read_text()
    start = text.index(title)
    rows = []
    for line in text[start:].splitlines()[1:]:
        if line.startswith("#"):
            break
        if line.startswith("|") and not set(line) <= set("|- "):
            rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows[1:]  # without the header row


def _fields(title: str) -> dict[str, int]:
    """``{field: length}`` of a message table (0 for a scalar, -1 for anything else)."""
    out = {}
    for cells in _section_rows(title):
        size = cells[1]
        k = int(size.strip("[]")) if re.fullmatch(r"\[\d+\]", size) else (
            0 if size == "scalar" else -1)
        for name in re.findall(r"`([a-z_A-Z]+)`", cells[0]):
            out[name] = k
    return out


@pytest.mark.parametrize("title,fields", [
    ("### `jaxest.Plan`", io.PLAN_FIELDS),
    ("### `jaxest.Imu`", io.IMU_FIELDS),
    ("### `jaxest.Wrench`", io.WRENCH_FIELDS),
    ("### `jaxest.Truth`", io.TRUTH_FIELDS),
    ("## Output of `jaxest filter`", io.ESTIMATE_FIELDS),
])
def test_every_message_table_is_the_codes(title, fields):
    documented = _fields(title)
    if title.startswith("### `jaxest.Plan`"):
        assert documented.pop("stance_switch") == -1  # an object or null (write._SWITCH_SCHEMA)
    assert documented == dict(fields)


def test_the_topics_and_schema_names_are_the_codes():
    rows = _section_rows("## Topics of an input log")
    documented = {}
    for cells in rows:
        schema = re.findall(r"`([\w.]+)`", cells[2])[0]
        for topic in re.findall(r"`(/[\w/]+)`", cells[0]):
            documented[topic] = schema
    assert documented == {t: s.schema for t, s in topics._SPECS.items()}


def test_the_robot_keys_are_the_codes():
    text = DOC.read_text()
    line = text[text.index("`jaxest.robot`"):].split("(thesis table F.1)")[0]
    keys = re.findall(r"`(\w+)`", line)
    assert keys == list(io.LOLA_ROBOT)


def test_the_copy_is_the_shared_contract():
    shared = ROOT.parent / "shared" / "LOG_FORMAT.md"
    if not shared.exists():
        pytest.skip("the shared contract is not beside this checkout")
    assert DOC.read_text() == shared.read_text()
