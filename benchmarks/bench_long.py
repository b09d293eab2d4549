"""A 10-minute log through `jaxest filter` as a user runs it: wall time and peak RSS, with an
empty compilation cache (cold) and then with the one that run filled (warm).

    python benchmarks/bench_long.py [--minutes 10] [--rounds 2] [--against TREE ...]

The log is `bench_convert.long_log`'s (`data/walk.mcap` repeated, wrenches at 1 kHz; 300,000
steps for 10 minutes), made once. Every run is a fresh process (`python -m jaxest filter LOG
-o OUT --overwrite`), timed from start to exit, its peak RSS from the kernel's accounting of
that process (`os.wait4`, KiB). With ``--against``, each round runs the other source trees
(`PYTHONPATH=TREE`, e.g. a `git worktree` of an older commit) in turn with this one, so that
the machine's speed of the minute hits them alike; compare within a round. Issue 14's targets:
30 s cold, 600 MB. Writes ``benchmarks/results/long-cpu2.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))


def run_filter(tree: Path, log: Path, out: Path, cache: Path) -> dict:
    """One ``jaxest filter`` process of ``tree``'s source: wall [s], peak RSS [KiB], exit code."""
    env = {**os.environ, "PYTHONPATH": str(tree), "JAXEST_CACHE_DIR": str(cache)}
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "jaxest", "filter", str(log), "-o", str(out),
                          "--overwrite"], env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE)
    assert p.stderr is not None
    err = p.stderr.read()
    _pid, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    code = os.waitstatus_to_exitcode(status)
    p.returncode = code  # reaped here: keep Popen from waiting again
    if code != 0:
        raise RuntimeError(f"{tree}: jaxest filter exited {code}: {err.decode()[-2000:]}")
    return {"wall_s": round(wall, 2), "peak_rss_kib": int(usage.ru_maxrss)}


def _commit(tree: Path) -> str:
    """The tree's commit (``+`` when it has changes), or "" outside git."""
    try:
        head = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(tree), "status", "--porcelain"],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""
    return head + ("+" if dirty else "")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--against", type=Path, nargs="*", default=[],
                    help="other source trees to alternate with this one")
    ap.add_argument("--log", type=Path, help="an existing long log (else one is made)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "long-cpu2.json")
    args = ap.parse_args(argv)
    trees = [ROOT, *[t.resolve() for t in args.against]]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        log = args.log
        if log is None:
            import bench_convert

            log = folder / "long.mcap"
            bench_convert.long_log(log, args.minutes)
        rows = []
        for r in range(args.rounds):
            for k, tree in enumerate(trees):
                cache = folder / f"cache-{r}-{k}"
                out = folder / f"est-{k}.mcap"
                cold = run_filter(tree, log, out, cache)
                warm = run_filter(tree, log, out, cache)
                rows.append({"round": r, "tree": str(tree), "commit": _commit(tree),
                             "cold": cold, "warm": warm})
                print(f"round {r} {tree}: cold {cold['wall_s']:.1f} s "
                      f"{cold['peak_rss_kib'] / 2**20:.3f} GB ({cold['peak_rss_kib']} KiB), "
                      f"warm {warm['wall_s']:.1f} s {warm['peak_rss_kib'] / 2**20:.3f} GB "
                      f"({warm['peak_rss_kib']} KiB)", flush=True)
    result = {"minutes": args.minutes, "log": str(args.log or "bench_convert.long_log"),
              "runs": rows, "python": sys.version.split()[0], "cpus": os.cpu_count(),
              "load_average": os.getloadavg(), "date": time.strftime("%Y-%m-%d %H:%M")}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
