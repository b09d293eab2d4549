"""Regenerate the sample logs in data/ (deterministic: fixed scenarios, seeds and durations).

    python data/make_samples.py                 # writes data/*.mcap
    python data/make_samples.py board.mcap      # only the named logs (the others stay as they are)

Each log is a LOG_FORMAT.md MCAP file with /plan, /imu, /ft/right, /ft/left and /truth,
simulated by jaxest.sim.simulate (the 3-D single-body simulator, independent of the
estimator's planar models).
"""

from __future__ import annotations

import sys
from pathlib import Path

import jaxest  # noqa: F401
from jaxest import synthetic
from jaxest.sim import simulate

SAMPLES = (  # (file, scenario, seed, duration [s])
    ("walk.mcap", "walk", 1, 6.0),
    ("step_in_place.mcap", "step_in_place", 2, 6.0),
    ("curve.mcap", "curve", 3, 6.0),
    ("push_x_75.mcap", "push_x_75", 4, 6.0),
    # 10 s: the 4 cm board lies 1.86-3.06 m ahead; the feet land on it at 5.6 and 6.5 s and
    # back on the floor at 8.0 and 8.8 s
    ("board.mcap", "board", 5, 10.0),
)


def main(folder: Path = Path(__file__).parent, names: list[str] | None = None) -> None:
    unknown = set(names or ()) - {s[0] for s in SAMPLES}
    if unknown:
        raise SystemExit(f"unknown sample log(s): {', '.join(sorted(unknown))}")
    for name, scen, seed, duration in SAMPLES:
        if names and name not in names:
            continue
        sim = simulate.simulate_scenario(scen, seed, duration)
        synthetic.write_simulated(folder / name, sim, scen, seed)
        print(f"wrote {folder / name} ({(folder / name).stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    args = sys.argv[1:]
    folders = [Path(a) for a in args if not a.endswith(".mcap")]
    main(folders[0] if folders else Path(__file__).parent, [a for a in args if a.endswith(".mcap")])
