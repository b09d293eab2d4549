"""The tuned-parameter file (:mod:`jaxest.tuned`): one reader and writer, one set of checks,
each refusal naming the file and the key; a refused file is never written."""

import json
import math

import pytest

from jaxest import tuned

GOOD = {"version": 1, "format": "jaxest.tuned_params", "config": {"n": 3, "m": 2},
        "Q_diag": [1e-6, 2e-6, 3.0], "R_diag": [0.5, 1],
        "Q_full": [[1e-6, 0.0, 0.0], [0.0, 2e-6, 1e-7], [0.0, 1e-7, 3.0]],
        "P0_diag": [1.0, 1.0, 1.0],
        "model_multipliers": {"c_cont": 1.2}, "model_paths": {"c_cont": "biped.contact.c_cont"}}


def test_what_is_written_is_read_back(tmp_path):
    path = tmp_path / "sub" / "tuned.json"
    assert tuned.write(path, GOOD) == GOOD
    assert tuned.read(path) == GOOD
    assert path.read_text().endswith("}\n") and json.loads(path.read_text()) == GOOD
    assert [p.name for p in path.parent.iterdir()] == ["tuned.json"]  # no temporary left


def _with(**changes):
    data = {**GOOD, **changes}
    return {k: v for k, v in data.items() if v is not ...}


@pytest.mark.parametrize("data, message", [
    ([1, 2], "holds a JSON object, not list"),
    (_with(version=2), "unsupported tuned-parameter version 2"),
    (_with(version=...), "unsupported tuned-parameter version None"),
    (_with(R_diag=...), "has no 'R_diag'"),
    (_with(Q_diag=[1e-6, -1.0, 3.0]), r"Q_diag\[1\] = -1.0 is not a positive finite variance"),
    (_with(R_diag=[0.5, None]), r"R_diag\[1\] = None is not a positive finite variance"),
    (_with(R_diag=[True, 1.0]), r"R_diag\[0\] = True is not a positive finite variance"),
    (_with(R_diag=[0.5, math.inf]), r"R_diag\[1\] = inf is not a positive finite variance"),
    (_with(R_diag="0.5"), "R_diag is not a list of variances"),
    (_with(P0_diag=[1.0, 0.0, 1.0]), r"P0_diag\[1\] = 0.0 is not a positive finite"),
    (_with(P0_diag=[1.0, 1.0]), "P0_diag has 2 entries, Q_diag 3"),
    (_with(Q_full=[[1e-6, 0.0], [0.0, 2e-6]]), "Q_full is not a 3 x 3 matrix"),
    (_with(Q_full=[[1e-6, 0, 0], [0, 2e-6, "x"], [0, 0, 3.0]]), r"Q_full\[1\]\[2\] = 'x'"),
    (_with(Q_full=[[1e-6, 0, 0], [0, 5e-6, 0], [0, 0, 3.0]]),
     r"Q_full\[1\]\[1\] = 5e-06 differs from Q_diag\[1\] = 2e-06"),
    (_with(model_multipliers={"c_cont": -1.0}), "model_multipliers\\['c_cont'\\] = -1.0"),
    (_with(model_multipliers={"m": 1.1}), "scales 'm' but model_paths has no entry"),
])
def test_every_path_refuses_the_same_bad_files(tmp_path, data, message):
    path = tmp_path / "tuned.json"
    path.write_text(json.dumps(data))
    with pytest.raises(tuned.TunedFileError, match=message) as info:
        tuned.read(path)
    assert str(info.value).startswith(str(path))
    with pytest.raises(ValueError, match=message):  # TunedFileError is a ValueError
        tuned.check(data, "mine")
    # the writer refuses it too, and leaves what was there
    out = tmp_path / "out.json"
    out.write_text("before")
    with pytest.raises(tuned.TunedFileError, match=message):
        tuned.write(out, data)
    assert out.read_text() == "before"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json", "tuned.json"]


def test_a_file_that_is_not_json_names_the_line_and_column(tmp_path):
    path = tmp_path / "tuned.json"
    path.write_text('{"version": 1,\n  "Q_diag": [1e-6,, 2]}')
    with pytest.raises(tuned.TunedFileError, match=r"tuned.json: not JSON .* line 2, column 19"):
        tuned.read(path)
    with pytest.raises(OSError):
        tuned.read(tmp_path / "missing.json")


def test_the_readers_of_the_project_are_this_one():
    """pipeline.load_params and tuning.read_params are jaxest.tuned.read (one definition)."""
    import tuning
    from jaxest import pipeline

    assert pipeline.load_params is tuned.read
    assert tuning.read_params is tuned.read
