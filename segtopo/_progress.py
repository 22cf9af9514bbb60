"""Progress of long stages on a terminal: frames done and time left, on one stderr line.

Shown only when stderr is a terminal and the ``CI`` environment variable is not set, so
pipes, log files and CI runs stay quiet; the first update comes after one second, so
quick stages print nothing.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable, Iterator


def interactive(stream=None) -> bool:
    """True when progress should be shown on ``stream`` (default stderr)."""
    stream = sys.stderr if stream is None else stream
    if os.environ.get("CI"):
        return False
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def _fmt_seconds(s: float) -> str:
    s = int(round(s))
    return f"{s // 60} min {s % 60:02d} s" if s >= 60 else f"{s} s"


def progress(items: Iterable, *, total: int | None, label: str, unit: str = "frames",
             stream=None, delay: float = 1.0) -> Iterator:
    """Yield ``items``, showing ``label: k/total frames, 12 s left`` on a terminal.

    Parameters
    ----------
    items : iterable
    total : int or None
        Number of items, when known (for the time left).
    label : str
        What is being done (e.g. ``"segment"``).
    unit : str
    stream : file, optional
        Default stderr.
    delay : float
        Seconds before the first update (quick work shows nothing).

    Examples
    --------
    >>> list(progress(range(3), total=3, label="x"))  # not a terminal: just the items
    [0, 1, 2]
    """
    stream = sys.stderr if stream is None else stream
    if not interactive(stream):
        yield from items
        return
    t0 = time.monotonic()
    shown = False
    last = 0.0
    done = 0
    for item in items:
        yield item
        done += 1
        now = time.monotonic()
        if now - t0 >= delay and (now - last >= 0.2 or done == total):
            text = f"{label}: {done}/{total} {unit}" if total else f"{label}: {done} {unit}"
            if total and done < total:
                text += f", {_fmt_seconds((now - t0) / done * (total - done))} left"
            stream.write("\r" + text + "\x1b[K")
            stream.flush()
            shown, last = True, now
    if shown:
        stream.write("\n")
        stream.flush()
