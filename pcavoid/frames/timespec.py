"""Time arguments: absolute nanoseconds, epoch seconds, RFC 3339, or +seconds from log start."""

from __future__ import annotations

import datetime as dt
import re

from pcavoid.errors import ConfigError

_INT = re.compile(r"^\d+$")
_FLOAT = re.compile(r"^\d+\.\d*$")
_FRACTION = re.compile(r"(?<=T\d\d:\d\d:\d\d)\.(\d+)")
_REL = re.compile(r"^\+(\d+(\.\d*)?|\.\d+)s?$")


def parse_time(text: str, log_start_ns: int | None) -> int:
    """Read a ``--start``/``--end`` value as integer nanoseconds since the epoch.

    - ``1730455451772510740``: nanoseconds since the epoch (as the mcap CLI takes them);
    - ``1730455451.77``: seconds since the epoch (with a decimal point);
    - ``2024-11-01T10:04:11.5Z``: RFC 3339 (UTC unless an offset is given);
    - ``+12.5`` or ``+12.5s``: seconds after the log's first message.
    """
    s = text.strip()
    if _INT.match(s):
        return int(s)
    if _FLOAT.match(s):
        whole, _, frac = s.partition(".")
        return int(whole) * 1_000_000_000 + int((frac + "0" * 9)[:9])
    m = _REL.match(s)
    if m:
        if log_start_ns is None:
            raise ConfigError(f"time {text!r} is relative to the log's start, but the log has no messages")
        seconds = m.group(1)
        whole, _, frac = seconds.partition(".")
        return log_start_ns + int(whole or 0) * 1_000_000_000 + int((frac + "0" * 9)[:9])
    # datetime keeps microseconds only: take the fraction of a second apart, to the nanosecond.
    frac_ns = 0
    m = _FRACTION.search(s)
    if m:
        frac_ns = int((m.group(1) + "0" * 9)[:9])
        s = s[: m.start()] + s[m.end() :]
    try:
        stamp = dt.datetime.fromisoformat(s.replace("Z", "+00:00").replace("z", "+00:00"))
    except ValueError:
        raise ConfigError(
            f"cannot read time {text!r}: give nanoseconds, epoch seconds with a decimal point, "
            "an RFC 3339 time, or +SECONDS from the log's start"
        ) from None
    if stamp.tzinfo is None:
        stamp = stamp.replace(tzinfo=dt.timezone.utc)
    delta = stamp - dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc)
    return (delta.days * 86_400 + delta.seconds) * 1_000_000_000 + frac_ns


def format_time(ns: int) -> str:
    """RFC 3339 UTC with nanoseconds, e.g. ``2023-11-14T22:13:20.000000000Z``."""
    sec, frac = divmod(int(ns), 1_000_000_000)
    base = dt.datetime.fromtimestamp(sec, tz=dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S")
    return f"{base}.{frac:09d}Z"
