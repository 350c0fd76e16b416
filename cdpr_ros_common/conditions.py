"""Degraded states that are logged once when they start and once when they end.

A real-time loop must not log every cycle, and a counter read only at exit hides what
happened; a :class:`Condition` turns a per-cycle or per-report boolean into two log lines
per episode and keeps what /diagnostics reports (active, since when, how many episodes).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

__all__ = ["Condition"]


@dataclass
class Condition:
    """One named degraded state of a node, logged by ``logger`` (an rclpy logger):
    the start at ``level`` ('warn' or 'error'), the end at INFO. ``update`` is cheap when
    nothing changes: call it where the state is known.

    >>> class Log:
    ...     def __init__(self): self.lines = []
    ...     def warning(self, text): self.lines.append(("WARN", text))
    ...     def error(self, text): self.lines.append(("ERROR", text))
    ...     def info(self, text): self.lines.append(("INFO", text))
    >>> log = Log()
    >>> c = Condition("stale setpoints", log)
    >>> c.update(True, "3 in 1 s"), c.update(True), c.update(False)
    (True, True, False)
    >>> log.lines[0], log.lines[1][1].startswith("stale setpoints ended after"), c.episodes
    (('WARN', 'stale setpoints: 3 in 1 s'), True, 1)
    """

    what: str
    logger: Any
    level: str = "warn"
    active: bool = False
    since: float = 0.0  # time.monotonic() of the start of the current episode
    episodes: int = 0
    detail: str = ""

    def update(self, active: bool, detail: str = "") -> bool:
        """Record whether the condition holds now; logs on the transitions. Returns active."""
        if active == self.active:
            if active and detail:
                self.detail = detail
            return active
        now = time.monotonic()
        self.active = active
        if not active:
            self.logger.info(f"{self.what} ended after {now - self.since:.3f} s")
            return False
        self.since, self.episodes, self.detail = now, self.episodes + 1, detail
        text = f"{self.what}: {detail}" if detail else self.what
        # one call site per severity: rclpy refuses two severities from one line
        if self.level == "error":
            self.logger.error(text)
        else:
            self.logger.warning(text)
        return True
