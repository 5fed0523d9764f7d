"""Progress of the long commands (``train``, ``eval``, ``bench``, ``bench fuzz``): one implementation.

On a terminal, a live ``rich`` bar with a status and the ETA. Anywhere else (a log file, ``nohup``, CI) plain lines,
one per ``every`` units or ``every_s`` seconds and always the first and the last, so a log stays line-based and
greppable. Without ``rich`` installed the plain lines are used on a terminal too.

The ETA is what the units timed *after the warm-up* say: the first units of a run compile (minutes for training), so
counting them would inflate the estimate; until a timed unit has finished the ETA is unknown (``?``), not a guess.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from collections.abc import Callable
from typing import TextIO


def format_eta(seconds: float) -> str:
    """``1h05m`` above an hour, ``4m07s`` below, ``?`` when unknown (the training log's format)."""
    if not math.isfinite(seconds):
        return "?"
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


class Eta:
    """Remaining seconds from the pace of the timed units.

    ``start``: units already done when timing began (a resumed run); the next ``warmup`` units are not timed (their
    end is the origin of the timed span). ``window``: only the last ``window`` timed units count (a pace that drifts,
    e.g. an obstacle curriculum, is followed); ``None``: all of them. ``clock``: seconds, injectable for tests.
    """

    def __init__(self, total: int, start: int = 0, warmup: int = 1, window: int | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        if warmup < 0 or (window is not None and window < 1):
            raise ValueError("warmup must be >= 0 and window >= 1")
        self.total, self.start, self.warmup, self.window, self.clock = total, start, warmup, window, clock
        self.done = start
        # (units done, time) from the end of the warm-up on; the first entry is the origin of the timed span
        self._marks: deque[tuple[int, float]] = deque(maxlen=None if window is None else window + 1)
        if warmup == 0:
            self._marks.append((start, clock()))

    def update(self, done: int) -> None:
        """``done`` units are finished now (counted from 0, like ``start`` and ``total``)."""
        self.done = done
        if done >= self.start + self.warmup:
            if self._marks and done <= self._marks[-1][0]:
                return
            self._marks.append((done, self.clock()))

    @property
    def timed(self) -> int:
        """Units finished after the warm-up (the ones the pace is measured on), within the window."""
        return self._marks[-1][0] - self._marks[0][0] if self._marks else 0

    def seconds_per_unit(self) -> float:
        """The timed units' mean duration; ``inf`` while none has finished."""
        if self.timed <= 0:
            return math.inf
        return (self._marks[-1][1] - self._marks[0][1]) / self.timed

    def remaining(self) -> float:
        """Seconds until ``total`` at the timed pace: 0 when done, ``inf`` while the pace is unknown."""
        left = self.total - self.done
        if left <= 0:
            return 0.0
        return left * self.seconds_per_unit()


def _default_line(description: str, done: int, total: int, status: str, eta: str | None) -> str:
    line = f"{description} {done}/{total}" if description else f"{done}/{total}"
    if status:
        line += f"  {status}"
    return line + (f"  ETA {eta}" if eta is not None else "")


class Progress:
    """A unit counter with a status and an ETA, shown live on a terminal and as periodic lines elsewhere.

    ``update(done, status)`` after each unit; ``notice(text)`` for what runs before the first one finishes (e.g. the
    compile); ``echo(text)`` for a line that stays (above the live bar on a terminal); ``close()`` at the end (or use
    it as a context manager). ``every``: a plain line each time ``done`` is a multiple of it; ``every_s``: a plain line
    when this many seconds passed since the last one (either or both), and then the first unit and the last always
    print; neither: no unit lines (the notices and echoes tell the story).
    ``line``: the plain line's format ``(description, done, total, status, eta) -> str``; ``eta=False``: no ETA
    (units too unalike to extrapolate from). ``terminal``: force the live display on or off (default: whether
    ``stream`` is a terminal and ``rich`` is installed).
    """

    def __init__(self, total: int, description: str = "", *, start: int = 0, warmup: int = 1,
                 window: int | None = None, every: int | None = 1, every_s: float | None = None, eta: bool = True,
                 line: Callable[[str, int, int, str, str | None], str] = _default_line,
                 stream: TextIO | None = None, terminal: bool | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.total, self.description, self.start = total, description, start
        self.every, self.every_s, self.show_eta, self.line, self.clock = every, every_s, eta, line, clock
        self.stream = stream if stream is not None else sys.stdout
        self.eta = Eta(total, start, warmup, window, clock)
        self.status = ""
        self._last_line_t = clock()
        self._live = None
        self._task = None
        if terminal is None:
            isatty = getattr(self.stream, "isatty", None)
            terminal = bool(isatty and isatty())
        if terminal:
            self._start_live()

    # -- the two displays ------------------------------------------------------------------------------------------
    def _start_live(self) -> None:
        try:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, SpinnerColumn, TextColumn, TimeElapsedColumn
            from rich.progress import Progress as RichProgress
            from rich.table import Column
        except ImportError:  # rich is in the train extra; without it the plain lines serve
            return
        def fixed() -> Column:
            return Column(no_wrap=True)

        columns = [SpinnerColumn(), TextColumn("{task.description}", table_column=fixed()),
                   BarColumn(bar_width=24), MofNCompleteColumn(table_column=fixed()),
                   TimeElapsedColumn(table_column=fixed())]
        if self.show_eta:
            columns.append(TextColumn("ETA {task.fields[eta]}", table_column=fixed()))
        columns.append(TextColumn("{task.fields[status]}", table_column=Column(ratio=1, overflow="fold")))
        self._live = RichProgress(*columns, console=Console(file=self.stream), transient=False,
                                  redirect_stdout=self.stream is sys.stdout, refresh_per_second=4)
        self._task = self._live.add_task(self.description, total=self.total, completed=self.start,
                                         status="", eta="?")
        self._live.start()

    @property
    def live(self) -> bool:
        """Whether the live (rich) display is on."""
        return self._live is not None

    def _write(self, text: str) -> None:
        self.stream.write(text + "\n")
        self.stream.flush()

    def eta_text(self) -> str:
        return format_eta(self.eta.remaining())

    # -- the interface ---------------------------------------------------------------------------------------------
    def notice(self, text: str) -> None:
        """Say what is running before the next unit ends: the live status on a terminal, one line elsewhere."""
        self.status = text
        if self._live is not None:
            self._live.update(self._task, status=text)
        else:
            self._write(text)

    def update(self, done: int, status: str = "") -> None:
        """``done`` units are finished (absolute, like ``start`` and ``total``); ``status`` describes the latest."""
        self.eta.update(done)
        self.status = status
        eta = self.eta_text() if self.show_eta else None
        if self._live is not None:
            self._live.update(self._task, completed=done, status=status, eta=eta or "")
            return
        if not self.every and self.every_s is None:
            return
        now = self.clock()
        due = (done == self.total or done - self.start == 1
               or (self.every is not None and self.every > 0 and done % self.every == 0)
               or (self.every_s is not None and now - self._last_line_t >= self.every_s))
        if due:
            self._last_line_t = now
            self._write(self.line(self.description, done, self.total, status, eta))

    def advance(self, status: str = "") -> None:
        """One more unit finished."""
        self.update(self.eta.done + 1, status)

    def echo(self, text: str) -> None:
        """A line that stays: printed above the live display on a terminal, as is elsewhere."""
        if self._live is not None:
            self._live.console.print(text, markup=False, highlight=False)
        else:
            self._write(text)

    def close(self) -> None:
        """Stop the live display (it stays on screen as its last state); idempotent."""
        if self._live is not None:
            self._live.stop()
            self._live = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
