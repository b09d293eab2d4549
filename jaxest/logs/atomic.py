"""Atomic file writes: :func:`atomic_path` (a temporary file next to the target, moved over
it only once complete) and :func:`write_json` on top of it. Every file jaxest writes (logs,
estimates, tables, tuned parameters, reports) goes through :func:`atomic_path`, so a failed
or interrupted write never leaves a half-written file and leaves an existing one untouched.

This module imports the standard library only.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from typing import Any

__all__ = ["atomic_path", "write_json"]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[str]:
    """Context manager for an atomic file write: yields a temporary path next to ``path``.

    Write the whole file to the yielded path. On normal exit it is fsynced and moved over
    ``path`` with :func:`os.replace` (an existing file keeps its permission bits); on any
    exception the temporary file is removed and an existing ``path`` is left untouched::

        with atomic_path("out.mcap") as tmp:
            with open(tmp, "wb") as f:
                ...
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp", dir=directory)
    os.close(fd)
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDWR)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        try:
            mode = os.stat(path).st_mode & 0o7777
        except FileNotFoundError:
            mode = 0o644
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):  # make the rename durable (not possible everywhere)
        dfd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def write_json(path: str | os.PathLike, data: Any) -> None:
    """Write ``data`` as indented JSON (a trailing newline; no NaN or Infinity, which JSON
    has not) to ``path`` atomically (:func:`atomic_path`), making its folder if needed."""
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"  # before any file is made
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
