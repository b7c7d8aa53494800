"""The one progress reporter of long work (co-simulation ticks, experiment chunks, area steps,
formal checks, soak and fuzz runs, the host tool's log readout).

Progress goes to stderr, so that it never mixes into a program's machine-readable stdout. On a
terminal it is a ``tqdm`` bar (with an ETA where the total is known); elsewhere (a log file, a CI
job, a pipe) a plain line at most every ``interval_s`` seconds and one at the end, never carriage
returns. ``ADRC_PROGRESS=bar|lines|off`` overrides the choice.

Reporting never touches what is computed: the reporter only reads the counts it is given.
"""

from __future__ import annotations

import os
import sys
import threading
import time

__all__ = ["Progress", "progress_mode"]

MODES = ("bar", "lines", "off")


def progress_mode(stream=None) -> str:
    """``"bar"`` on a terminal, ``"lines"`` elsewhere, unless ``ADRC_PROGRESS`` says otherwise."""
    forced = os.environ.get("ADRC_PROGRESS")
    if forced in MODES:
        return forced
    stream = sys.stderr if stream is None else stream
    try:
        return "bar" if stream.isatty() else "lines"
    except (AttributeError, ValueError):
        return "lines"


def _fmt_s(seconds):
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}:{rest // 60:02d}:{rest % 60:02d}" if hours else f"{rest // 60}:{rest % 60:02d}"


class Progress:
    """Progress of one piece of work of ``total`` units (``None``: unknown).

    Parameters
    ----------
    desc : str
        What is being done (``"cosim RTL"``).
    total : int or None
        Units of the whole work; gives the percentage and the ETA.
    unit : str
        Name of a unit (``"tick"``, ``"chunk"``, ``"check"``).
    interval_s : float
        Lines mode: seconds between lines.
    stream : file, optional
        Default ``sys.stderr``.
    extra : callable, optional
        ``extra(n, elapsed_s) -> str`` appended to each report (e.g. the real-time factor).
    heartbeat : bool
        Report every ``interval_s`` even without an update (from a thread): for work of few,
        long steps (a formal check, a place and route run), so that the elapsed time shows.

    Use as a context manager, or call :meth:`close`; :meth:`update` adds units, :meth:`set`
    sets the count.
    """

    def __init__(self, desc, total=None, *, unit="it", interval_s=5.0, stream=None,
                 extra=None, heartbeat=False):
        self.desc, self.total, self.unit = desc, total, unit
        self.interval_s, self.extra = interval_s, extra
        self.stream = sys.stderr if stream is None else stream
        self.mode = progress_mode(self.stream)
        self.n = 0
        self.t0 = time.monotonic()
        self._last_line = self.t0
        self._closed = False
        self._bar = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        if self.mode == "bar":
            from tqdm import tqdm
            self._bar = tqdm(total=total, desc=desc, unit=unit, file=self.stream,
                             dynamic_ncols=True, leave=True)
        if heartbeat and self.mode != "off":
            threading.Thread(target=self._beat, daemon=True).start()

    def _beat(self):
        while not self._stop.wait(self.interval_s):
            with self._lock:
                if self._closed:
                    return
                if self._bar is not None:
                    self._bar.refresh()
                elif time.monotonic() - self._last_line >= self.interval_s:
                    self._last_line = time.monotonic()
                    self._line(self._last_line)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def set(self, n):
        """Set the count of units done to ``n``."""
        self.update(n - self.n)

    def update(self, n=1):
        """Add ``n`` units done."""
        with self._lock:
            self.n += n
            now = time.monotonic()
            if self._bar is not None:
                if self.extra is not None:
                    self._bar.set_postfix_str(self.extra(self.n, now - self.t0), refresh=False)
                self._bar.update(n)
            elif self.mode == "lines" and now - self._last_line >= self.interval_s:
                self._last_line = now
                self._line(now)

    def write(self, text):
        """A message that does not break the bar."""
        with self._lock:
            self._write(text)

    def _write(self, text):
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        elif self.mode != "off":
            print(text, file=self.stream, flush=True)

    def _line(self, now):
        elapsed = now - self.t0
        parts = [f"{self.desc}: {self.n}" + (f"/{self.total}" if self.total else "")
                 + f" {self.unit}s"]
        if self.total:
            parts.append(f"{100 * self.n / self.total:.0f} %")
        parts.append(f"{_fmt_s(elapsed)} elapsed")
        if self.total and self.n:
            parts.append(f"ETA {_fmt_s(elapsed * (self.total - self.n) / self.n)}")
        if self.extra is not None:
            parts.append(self.extra(self.n, elapsed))
        print(", ".join(parts), file=self.stream, flush=True)

    def close(self):
        self._stop.set()
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._bar is not None:
                self._bar.close()
            elif self.mode == "lines":
                self._line(time.monotonic())
