"""Writing a long estimate: ``jaxest.logs.mcap_writer`` against the ``mcap`` package's Writer.

Writes the outputs of ``jaxest filter`` for a ``--minutes`` log (``data/walk.mcap`` repeated,
as ``bench_convert.py`` makes it; the estimate is random numbers of the default estimator's
layout, since only the writing is timed) twice with each writer, alternating, in one run:

    python benchmarks/bench_writer.py [--minutes 10]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_convert import long_log  # noqa: E402

from jaxest import io, pipeline  # noqa: E402
from jaxest.biped import estimator as E  # noqa: E402
from jaxest.logs import write  # noqa: E402


def mcap_package_writer(path, streams, metadata, compression, chunk_size):
    """``jaxest.logs.write._write_mcap`` as it was with the mcap package's Writer (the peer)."""
    from mcap.writer import CompressionType, Writer

    times = np.concatenate([s.t_ns for s in streams])
    which = np.concatenate([np.full(s.t_ns.shape[0], j) for j, s in enumerate(streams)])
    order = np.lexsort((which, times))
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=chunk_size)
        w.start(profile="", library="jaxest.io")
        cids = [w.register_channel(s.topic, "json",
                                   w.register_schema(s.schema, "jsonschema", s.schema_data))
                for s in streams]
        for name, data in metadata.items():
            w.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        gens = [s.payloads for s in streams]
        for j, tn in zip(which[order].tolist(), times[order].tolist()):
            w.add_message(cids[j], tn, next(gens[j]), tn)
        w.finish()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        long_log(Path(tmp) / "long.mcap", args.minutes)
        lg = io.read_log(Path(tmp) / "long.mcap")
        T = lg.t_ns.shape[0]
        config = E.EstimatorConfig()
        rng = np.random.default_rng(0)
        est = pipeline.LogEstimate(
            mean=rng.normal(size=(T, config.n)) * 1e-3, P_diag=np.full((T, config.n), 1e-6),
            com_position=rng.normal(size=(T, 3)), com_velocity=rng.normal(size=(T, 3)),
            log_likelihood=np.zeros(T), nis=np.zeros(T), dof=np.zeros(T),
            iterations=np.ones(T), converged=np.ones(T, bool), reset=np.zeros(T, bool),
            smoothed_mean=None, smoothed_P_diag=None, health=np.zeros(T, np.int32),
            nis_ratio=np.zeros(T))
        ours = write._write_mcap
        out = Path(tmp) / "estimate.mcap"
        try:
            for label, fn in (("jaxest.logs.mcap_writer", ours),
                              ("mcap.Writer", mcap_package_writer)) * 2:
                write._write_mcap = fn
                t0 = time.perf_counter()
                pipeline.write_outputs(out, lg, est, config=config)
                print(f"{label}: {time.perf_counter() - t0:.1f} s for {T} steps, "
                      f"{os.path.getsize(out) / 1e6:.0f} MB")
        finally:
            write._write_mcap = ours


if __name__ == "__main__":
    main()
