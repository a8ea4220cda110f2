"""Progress reporting on stderr: a small bar with rate and ETA, silenced by ``-q``.

Library code never prints; long-running functions accept ``progress: ProgressFn | None`` and call
``progress(done, total, unit)``. The CLI passes a :class:`ProgressBar`.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO

ProgressFn = Callable[[float, float | None, str], None]
"""``progress(done, total_or_None, unit)``; may be called often, must be cheap."""


def _fmt_eta(seconds: float) -> str:
    if seconds != seconds or seconds == float("inf"):
        return "--:--"
    m, s = divmod(int(seconds + 0.5), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class ProgressBar:
    """A carriage-return progress line on a TTY; occasional plain lines otherwise.

    Use as ``with ProgressBar("render", enabled=not quiet) as bar: fn(progress=bar)``.
    """

    def __init__(
        self,
        label: str,
        *,
        enabled: bool = True,
        stream: TextIO | None = None,
        min_interval_s: float = 0.2,
    ) -> None:
        self.label = label
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.min_interval_s = min_interval_s
        self._t0 = time.monotonic()
        self._last = 0.0
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._shown = False
        if not self._tty:
            self.min_interval_s = max(min_interval_s, 5.0)

    def __call__(self, done: float, total: float | None = None, unit: str = "it") -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        finished = total is not None and done >= total
        if not finished and now - self._last < self.min_interval_s:
            return
        self._last = now
        elapsed = max(now - self._t0, 1e-9)
        rate = done / elapsed
        if total:
            frac = min(done / total, 1.0)
            width = 24
            bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
            eta = (total - done) / rate if rate > 0 else float("inf")
            line = (
                f"{self.label} [{bar}] {frac * 100:5.1f}% {done:.0f}/{total:.0f} {unit} "
                f"{rate:.1f} {unit}/s ETA {_fmt_eta(eta)}"
            )
        else:
            line = f"{self.label} {done:.0f} {unit} {rate:.1f} {unit}/s"
        if self._tty:
            self.stream.write("\r" + line + "\x1b[K")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self._shown = True

    def close(self) -> None:
        if self.enabled and self._shown and self._tty:
            self.stream.write("\n")
            self.stream.flush()

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
