"""Progress of a walk or a sweep as users expect it: a tqdm bar (steps, rate, ETA) on a terminal,
plain periodic lines where the output is a log (CI, a pipe, a file), never carriage-return
lines piling up in a log. ATRIAS_PROGRESS=bar|plain|off overrides the choice."""

from __future__ import annotations

import os
import sys
import time


def _format_duration(seconds: float) -> str:
    if seconds != seconds or seconds == float("inf"):  # NaN or unknown
        return "?"
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}" if seconds >= 3600 \
        else f"{seconds // 60}:{seconds % 60:02d}"


class _Bar:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self):
        pass


class PlainProgress(_Bar):
    """One line per `every_fraction` of the total or per `every_s` seconds, whichever comes first
    (and one at the end): `[desc] 120/1000 step (12 %), 1.6 step/s, elapsed 1:15, ETA 9:10`."""

    def __init__(self, total: int, desc: str, unit: str, stream, every_s: float = 30.0, every_fraction: float = 0.1):
        self.total, self.desc, self.unit, self.stream = total, desc, unit, stream
        self.every_s, self.every_count = every_s, max(1, int(total * every_fraction))
        self.n = 0
        self._started = time.monotonic()
        self._last_time, self._last_n = self._started, 0

    def set(self, n: int):
        self.n = n
        now = time.monotonic()
        if n >= self.total or n - self._last_n >= self.every_count or now - self._last_time >= self.every_s:
            self._line(now)

    def set_total(self, total: int):
        self.total = total

    def _line(self, now: float):
        if self.n == self._last_n and self._last_time != self._started:
            return  # nothing new since the last line
        elapsed = now - self._started
        rate = self.n / elapsed if elapsed > 0 else float("nan")
        eta = (self.total - self.n) / rate if rate > 0 else float("nan")
        percent = 100 * self.n / self.total if self.total else 100.0
        self.stream.write(f"[{self.desc}] {self.n}/{self.total} {self.unit} ({percent:.0f} %), {rate:.2f} {self.unit}/s, "
                          f"elapsed {_format_duration(elapsed)}, ETA {_format_duration(eta)}\n")
        self.stream.flush()
        self._last_time, self._last_n = now, self.n

    def write(self, line: str, file=None):
        print(line, file=file or sys.stdout, flush=True)

    def close(self):
        if self.n != self._last_n:
            self._line(time.monotonic())


class TerminalProgress(_Bar):
    def __init__(self, total: int, desc: str, unit: str, stream):
        from tqdm import tqdm

        self._tqdm = tqdm
        self.bar = tqdm(total=total, desc=desc, unit=unit, file=stream, dynamic_ncols=True)

    @property
    def n(self) -> int:
        return self.bar.n

    def set(self, n: int):
        self.bar.update(n - self.bar.n)

    def set_total(self, total: int):
        self.bar.total = total
        self.bar.refresh()

    def write(self, line: str, file=None):
        self._tqdm.write(line, file=file or sys.stdout)

    def close(self):
        self.bar.close()


class NoProgress(_Bar):
    n = 0

    def set(self, n: int):
        self.n = n

    def set_total(self, total: int):
        pass

    def write(self, line: str, file=None):
        print(line, file=file or sys.stdout, flush=True)


def progress(total: int, desc: str, unit: str = "step", enabled: bool = True, stream=None):
    """A bar on a terminal, plain lines in a log (see the module's docstring); use as a context."""
    stream = stream or sys.stderr
    style = os.environ.get("ATRIAS_PROGRESS", "").strip().lower()
    if style not in ("", "bar", "plain", "off"):
        raise ValueError(f"ATRIAS_PROGRESS={style!r}: expected bar, plain or off")
    if not enabled or style == "off":
        return NoProgress()
    if style == "bar" or (style == "" and hasattr(stream, "isatty") and stream.isatty()):
        return TerminalProgress(total, desc, unit, stream)
    return PlainProgress(total, desc, unit, stream)
