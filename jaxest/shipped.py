"""Programs traced ahead and shipped with jaxest's source: a fresh install's first run
neither traces nor lowers them.

A process that finds a program neither in the cache folder nor here traces it: about 3.4 s
of a first ``jaxest filter`` (tracing 2.8 s, lowering 0.6 s, on the 2-core machine) and
1.8 s of the simulator in ``jaxest demo`` (1.1 s and 0.6 s). XLA still compiles the program
on the user's machine (an executable is specific to its CPU); only the portable
``jax.export`` module is shipped, in :data:`jaxest.cache.SHIPPED`
(``jaxest/shipped_programs/``), with a manifest naming the environment it was traced in.

A program's file name is :func:`jaxest.cache.program_name`: a digest of its key, its
arguments' shapes, jaxest's source, the jax and jaxlib versions and the backend. A program
traced from other code is therefore never used, only missed. Every change to jaxest's source
changes every name, so the programs are traced again with::

    python -m jaxest.shipped

(about 12 s; ``tests/test_cache.py`` fails, naming this command, while they are stale).
What is shipped (:func:`specs`): the filter's chunk program of each named estimator for one
log (``jaxest filter``, ``evaluate``, ``demo``, :func:`jaxest.filter_log`), and the simulator
for the demo's 6 s and ``jaxest simulate``'s 10 s (any scenario and seed), all on the CPU.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, NamedTuple

from jaxest import cache

MANIFEST = "manifest.json"


class Spec(NamedTuple):
    """One shipped program: what it is, and what :func:`jaxest.cache.stored_program` gets."""

    what: str
    fn: Callable[..., tuple]
    args: tuple
    key: str


def specs() -> list[Spec]:
    """The programs shipped (see the module docstring), built as the commands build them."""
    from jaxest import pipeline
    from jaxest.biped import estimator as E
    from jaxest.sim import simulate as S

    out = []
    for name in E.ESTIMATORS:
        config = pipeline.estimator_config(name)
        fn, key = pipeline.chunk_program(config)
        out.append(Spec(f"filter chunk, --estimator {name}, one log", fn,
                        pipeline.chunk_arguments(config), key))
    for duration in (6.0, 10.0):
        fn, args, key = S.scenario_program("walk", 0, duration)
        out.append(Spec(f"simulator, {duration:g} s", fn, args, key))
    return out


def build(folder: Path = cache.SHIPPED) -> list[Path]:
    """Trace and lower every :func:`specs` program into ``folder`` (replacing what was there,
    nothing compiled), write its manifest, and return the program files."""
    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.glob("*.jaxprogram"):
        old.unlink()
    files, listing = [], {}
    for spec in specs():
        path = folder / f"{cache.program_name(spec.args, spec.key)}.jaxprogram"
        path.write_bytes(bytes(cache.export_program(spec.fn, spec.args)))
        files.append(path)
        listing[path.name] = spec.what
    manifest = {"environment": cache.environment(), "programs": listing}
    (folder / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    return files


def stale(folder: Path = cache.SHIPPED) -> list[str]:
    """What is wrong with the shipped programs for the running source: each expected program
    that is missing, and each file no program of this source would read; empty when they are
    current. Only meaningful in the manifest's environment
    (:func:`jaxest.cache.environment`)."""
    want = {f"{cache.program_name(s.args, s.key)}.jaxprogram": s.what for s in specs()}
    have = {p.name for p in folder.glob("*.jaxprogram")}
    return ([f"missing: {what} ({name})" for name, what in want.items() if name not in have]
            + [f"not read by this source: {name}" for name in sorted(have - set(want))])


def main() -> None:
    for path in build():
        print(f"{path.name}  {path.stat().st_size / 1e3:.0f} kB")


if __name__ == "__main__":
    main()
