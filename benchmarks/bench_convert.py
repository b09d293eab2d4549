"""Conversion speed of ``jaxest convert`` (issue 16): a 10-minute ROS 2 bag with 1 kHz wrenches.

The bag is made from ``data/walk.mcap`` repeated to ``--minutes`` (plan 500 Hz, IMU 200 Hz,
both foot wrenches at 1 kHz: each plan step's sample and one 1 ms later), written as a
rosbag2 in MCAP and in SQLite storage by :func:`jaxest.bags.write_bag` with the IMU rotated
and the wrenches in their sensor frames; then each bag is converted as ``jaxest convert``
does, and its CDR messages are decoded once more by ``rosbags``' own deserialiser (the peer).

    python benchmarks/bench_convert.py [--minutes 10] [--out DIR]

Prints messages per second of the whole conversion (read, decode, transform, write) and of
the decoding alone, against the peer, in one run.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from jaxest import bags, io
from jaxest.logs import cdr

ROOT = Path(__file__).resolve().parents[1]


def long_log(path: Path, minutes: float) -> int:
    """Write ``data/walk.mcap`` repeated to ``minutes``, wrenches at 1 kHz; returns the
    number of messages."""
    lg = io.read_log(ROOT / "data" / "walk.mcap")
    T0 = lg.t_ns.shape[0]
    step = int(np.median(np.diff(lg.t_ns)))
    reps = int(np.ceil(minutes * 60e9 / (T0 * step)))
    T = reps * T0
    t = lg.t_ns[0] + step * np.arange(T, dtype=np.int64)
    plan = {"t_ns": t, "switch": np.tile(lg.switch, reps),
            "switch_shift": np.tile(lg.switch_shift, (reps, 1)),
            "switch_yaw": np.tile(lg.switch_yaw, reps)}
    for name, k in io.PLAN_FIELDS:
        a = getattr(lg, name)
        plan[name] = np.tile(a, (reps, 1) if k else reps)
    imu = np.tile(lg.imu_mask, reps)
    sensors = {"/imu": {"t_ns": t[imu],
                        **{n: np.tile(getattr(lg, "imu_" + n), (reps, 1))[imu]
                           for n, _ in io.IMU_FIELDS}}}
    for side in ("right", "left"):
        f = np.repeat(np.tile(getattr(lg, f"ft_{side}_force"), (reps, 1)), 2, axis=0)
        m = np.repeat(np.tile(getattr(lg, f"ft_{side}_torque"), (reps, 1)), 2, axis=0)
        tt = np.stack([t, t + step // 2], axis=1).reshape(-1)
        sensors[f"/ft/{side}"] = {"t_ns": tt, "force": f, "torque": m}
    io.write_log(path, plan, sensors=sensors)
    return T + int(imu.sum()) + 4 * T


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=None,
                    help="folder for the files (default: temporary)")
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory() if args.out is None else None
    folder = Path(tmp.name) if tmp else args.out
    folder.mkdir(parents=True, exist_ok=True)
    log = folder / "long.mcap"
    t0 = time.perf_counter()
    n = long_log(log, args.minutes)
    print(f"log: {args.minutes:g} min, {n} messages ({time.perf_counter() - t0:.1f} s to write)")
    q_imu = np.array([0.1, -0.2, 0.3, 0.9])
    q_imu /= np.linalg.norm(q_imu)
    q_ft = [0.0, np.sin(np.pi / 4), 0.0, np.cos(np.pi / 4)]
    for storage in ("mcap", "sqlite3"):
        bag = folder / f"long_{storage}"
        t0 = time.perf_counter()
        bags.write_bag(log, bag, storage=storage, imu_rotation=q_imu, ft_rotation=q_ft,
                       ft_offset=(0.01, -0.02, 0.03), map_path=folder / "map.toml")
        t_write = time.perf_counter() - t0
        bag_map = bags.read_map(folder / "map.toml")
        t0 = time.perf_counter()
        report = bags.convert(bag, folder / f"converted_{storage}.mcap", bag_map)
        t_conv = time.perf_counter() - t0
        m = sum(report.messages.values())
        print(f"{storage}: bag written in {t_write:.1f} s; converted {m} messages in "
              f"{t_conv:.1f} s = {m / t_conv:,.0f} messages/s")
    # decoding alone: the vectorised CDR path against rosbags' deserialiser, same messages
    from rosbags.highlevel import AnyReader

    with AnyReader([folder / "long_mcap"]) as reader:
        conn = next(c for c in reader.connections if c.topic == bags.BAG_TOPICS["/ft/right"])
        datas = [d for _c, _t, d in reader.messages(connections=[conn])]
        t0 = time.perf_counter()
        fast = cdr.decode(conn.msgtype, datas)
        t_fast = time.perf_counter() - t0
        k = min(len(datas), 100_000)
        t0 = time.perf_counter()
        slow = cdr.decode_slow(conn.msgtype, datas[:k],
                               lambda d: reader.deserialize(d, conn.msgtype))
        t_slow = (time.perf_counter() - t0) * len(datas) / k
    assert np.array_equal(fast.fields["force"][:k], slow.fields["force"])
    print(f"decoding {len(datas)} WrenchStamped: jaxest.cdr {len(datas) / t_fast:,.0f}/s, "
          f"rosbags {len(datas) / t_slow:,.0f}/s ({t_slow / t_fast:.1f}x)")
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
