"""The thesis's findings of sec. 4.1/4.2, with ground truth, on the sample logs of data/
(simulated by the 3-D simulator, not by the estimator's own model)."""

from pathlib import Path

import pytest

from jaxest import io
from studies.findings import measure

DATA = Path(__file__).resolve().parents[2] / "data"


@pytest.fixture(scope="module")
def step_in_place():
    log = io.read_log(DATA / "step_in_place.mcap", require_truth=True)
    return {meas: measure(log, meas) for meas in ("FULL", "ACC")}


def test_z_acc_is_not_fully_observable_at_5_s_and_z_full_is(step_in_place):
    assert step_in_place["FULL"].rank_5s == 12  # Z_full = I
    assert step_in_place["ACC"].rank_5s < 12  # horizontal positions act on nothing


def test_trace_P_grows_without_bound_for_z_acc_and_stays_bounded_for_z_full(step_in_place):
    full, acc = step_in_place["FULL"], step_in_place["ACC"]
    assert abs(full.trace_end - full.trace_3s) < 0.01 * full.trace_end  # settled
    assert full.trace_slope < 1e-3  # per second
    assert acc.trace_slope > 100.0  # linear growth (the F.5 Q of the unobserved positions)
    assert acc.trace_end > 1.5 * acc.trace_3s


def test_horizontal_position_drifts_while_velocity_and_height_do_not(step_in_place):
    f = step_in_place["FULL"]
    pos0, pos1 = f.position_error
    vel0, vel1 = f.velocity_error
    z0, z1 = f.z_error
    assert pos1 > 5 * pos0  # the error of the horizontal position keeps growing
    assert vel1 < 2 * vel0 and vel1 < 1e-3  # horizontal velocity: no drift, below 1 mm/s
    assert z1 < 2 * z0 and z1 < 2e-3  # height: no drift, below 2 mm
