"""Regenerate the sample logs in data/ (deterministic: fixed scenarios, seeds and durations).

    python data/make_samples.py            # writes data/*.mcap

Each log is a LOG_FORMAT.md MCAP file with /plan, /imu, /ft/right, /ft/left and /truth,
simulated by jaxest.biped.simulate (the 3-D single-body simulator, independent of the
estimator's planar models).
"""

from __future__ import annotations

import sys
from pathlib import Path

import jaxest  # noqa: F401
from jaxest import synthetic
from jaxest.biped import simulate

SAMPLES = (  # (file, scenario, seed, duration [s])
    ("walk.mcap", "walk", 1, 6.0),
    ("step_in_place.mcap", "step_in_place", 2, 6.0),
    ("curve.mcap", "curve", 3, 6.0),
    ("push_x_75.mcap", "push_x_75", 4, 6.0),
)


def main(folder: Path = Path(__file__).parent) -> None:
    for name, scen, seed, duration in SAMPLES:
        sim = simulate.simulate_scenario(scen, seed, duration)
        synthetic.write_simulated(folder / name, sim, scen, seed)
        print(f"wrote {folder / name} ({(folder / name).stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent)
