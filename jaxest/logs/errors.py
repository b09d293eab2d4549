"""The log readers' error: :class:`LogFormatError`, and the helpers that write its text.

A refused log is named down to the byte that breaks the contract: the file, the topic, the
first offending message (its index within the channel, from 0, and its ``log_time`` in
integer ns and in exact decimal seconds) and the field, in the form::

    <path>: topic '/imu', message #12 at log_time 1000 ns (0.000001000 s), field 'x': <why>

(the parts that do not apply are left out). Every reader of :mod:`jaxest.logs` raises it.

This module imports the standard library only.
"""

from __future__ import annotations

from typing import Any

__all__ = ["LogFormatError"]


class LogFormatError(ValueError):
    """A log breaks LOG_FORMAT.md. The message names file, topic, message (time) and field.

    Attributes ``path``, ``topic``, ``index`` (message number within its channel, from 0),
    ``log_time_ns`` and ``field`` hold the same facts for programs (None where not applicable).
    """

    def __init__(
        self,
        path: str,
        reason: str = "the log breaks LOG_FORMAT.md",
        topic: str | None = None,
        index: int | None = None,
        log_time_ns: int | None = None,
        field: str | None = None,
    ) -> None:
        self.path, self.reason, self.topic = path, reason, topic
        self.index, self.log_time_ns, self.field = index, log_time_ns, field
        super().__init__(_error_text(path, reason, topic, index, log_time_ns, field))

    def __reduce__(self):  # keep pickling (multiprocessing) working with the keyword fields
        return (
            type(self),
            (self.path, self.reason, self.topic, self.index, self.log_time_ns, self.field),
        )


def _seconds(ns: int) -> str:
    """Integer ns as exact decimal seconds with 9 digits (no float rounding)."""
    sign, ns = ("-", -ns) if ns < 0 else ("", ns)
    return f"{sign}{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def _error_text(
    path: str,
    reason: str,
    topic: str | None,
    index: int | None,
    log_time_ns: int | None,
    field: str | None,
) -> str:
    """``"<path>: topic '<t>', message #<i> at log_time <ns> ns (<s> s), field '<f>': <why>"``.

    Parts that do not apply are left out.
    """
    parts = []
    if topic is not None:
        parts.append(f"topic {topic!r}")
    if index is not None or log_time_ns is not None:
        msg = "message" if index is None else f"message #{index}"
        if log_time_ns is not None:
            msg += f" at log_time {int(log_time_ns)} ns ({_seconds(int(log_time_ns))} s)"
        parts.append(msg)
    if field is not None:
        parts.append(f"field {field!r}")
    where = f"{path}: " + ", ".join(parts) if parts else str(path)
    return f"{where}: {reason}"


def _where(t_ns: int) -> str:
    """``"log_time <ns> ns (<s> s)"``, for warnings and errors that point at a time."""
    return f"log_time {t_ns} ns ({_seconds(t_ns)} s)"


def _short(v: Any) -> str:
    """A short repr for error messages."""
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."
