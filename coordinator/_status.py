"""What a run shows while it runs: a progress bar and a status line on stderr, and the run's events as they come."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

from coordinator._collector import Collector
from swarm.node import Node
from swarm.scenario import Scenario

__all__ = ["Status", "bar", "status_line"]


class Status:
    """A progress bar and a live status line on a terminal; a line every few seconds otherwise, and the last
    one at the end (a run shorter than that would otherwise leave no status line in a log at all). `quiet`: no
    status line and no event lines (an in-process run inside a program of its own)."""

    def __init__(self, *, enabled: bool, quiet: bool = False) -> None:
        self.enabled = enabled and not quiet
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.last = 0.0
        self.text = ""  # the newest status line
        self.printed = ""  # the newest one a non-terminal was given
        self._later: str | Callable[[], str] | None = None  # the newest one given and not shown yet

    def echo(self, text: str) -> None:
        if self.quiet:
            return
        if self.tty:
            sys.stderr.write("\r\033[K")
        print(text, file=sys.stderr, flush=True)

    def update(self, text: str | Callable[[], str], *, force: bool = False) -> None:
        """Show `text` (a terminal: at most every 0.1 s; a log: every 5 s). A callable is called only when its
        line is shown: a status line reads the run's error, which costs milliseconds at 10,000 agents."""
        if not self.enabled:
            return
        now = time.monotonic()
        if not (force or now - self.last > (0.1 if self.tty else 5.0)):
            self._later = text
            return
        self._later = None
        text = text() if callable(text) else text
        self.text = text
        if self.tty:
            sys.stderr.write("\r\033[K" + text)
            sys.stderr.flush()
            self.last = now
        elif text:  # "" clears a terminal's line: nothing to log
            print(text, file=sys.stderr, flush=True)
            self.last, self.printed = now, text

    def finish(self) -> None:
        if not self.enabled:
            return
        if self._later is not None:  # the newest line, never shown
            self.text = self._later() if callable(self._later) else self._later
            self._later = None
        if self.tty:
            sys.stderr.write("\n")
        elif self.text and self.text != self.printed:
            print(self.text, file=sys.stderr, flush=True)


def bar(done: int, total: int, width: int = 24) -> str:
    f = int(width * done / max(total, 1))
    return f"[{'#' * f}{'.' * (width - f)}] {100 * done / max(total, 1):5.1f}%"


def status_line(sc: Scenario, collector: Collector, node: Node, rate_per_s: float) -> str:
    done = collector.n_ticks
    err = collector.current_error()
    err_text = f"{err[0]} {err[1]:.2e}" if err else ""
    alive = node.agents_alive.count()
    return (f"{bar(done, sc.n_steps)} t={done * sc.dt_s:6.2f}s  agents {alive}/{sc.n_agents}  "
            f"{rate_per_s:7.0f} msg/s  {err_text}")
