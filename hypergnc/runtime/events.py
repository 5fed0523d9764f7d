"""The daemon's event lines printed off its loop (tier 0): ``hypergnc run`` and ``hypergnc hil`` hand the daemon
``EventPrinter.put`` as its echo, so that a slow terminal or a full pipe holds up the printing, never the control
loop (which notes the events) or the HIL plant."""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable


class EventPrinter:
    """Hands each line to ``echo`` from a thread of its own, in order; ``put`` never blocks."""

    def __init__(self, echo: Callable[[str], object], prefix: str = "") -> None:
        self._echo, self._prefix = echo, prefix
        self._lines: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._print, name="hgnc-events", daemon=True)
        self._thread.start()

    def put(self, line: str) -> None:
        self._lines.put(line)

    def _print(self) -> None:
        while (line := self._lines.get()) is not None:
            try:
                self._echo(f"{self._prefix}{line}")
            except Exception:  # noqa: BLE001 - a closed or broken stdout: the flight goes on without its echo
                pass

    def close(self, timeout_s: float = 5.0) -> None:
        """Print what is left (waiting at most ``timeout_s``), then stop: before the final report is printed."""
        self._lines.put(None)
        self._thread.join(timeout=timeout_s)
