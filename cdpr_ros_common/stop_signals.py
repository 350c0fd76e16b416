"""SIGINT/SIGTERM for a process whose main thread may wait in C.

rclpy's own handler shuts the context down at once; a node that must stop in order (its
real-time loop, then what its publisher ring still holds, then the context) takes the
signals itself.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable

__all__ = ["StopSignals"]

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """SIGINT/SIGTERM for a node whose main thread waits in C: rclpy's own handler shuts the
    context down at once, before the loop has stopped, so what the publisher ring still
    held could not be published. Here any thread that receives the signal writes it to a
    pipe (CPython's C handler, ``signal.set_wakeup_fd``), and a thread reading the pipe
    stops the node in order: loop, ring, context. Main thread only (the signal module's
    rule)."""

    def __init__(self) -> None:
        self._read, self._write = os.pipe()
        os.set_blocking(self._write, False)
        self._old_fd = signal.set_wakeup_fd(self._write)
        self._old = {s: signal.signal(s, lambda *_: None) for s in _STOP_SIGNALS}
        self._done = False
        self._thread: threading.Thread | None = None

    def watch(self, on_stop: Callable[[], None]) -> None:
        """Call ``on_stop`` from a thread of its own when SIGINT or SIGTERM arrives."""

        def wait() -> None:
            os.read(self._read, 1)
            if not self._done:
                on_stop()

        self._thread = threading.Thread(target=wait, name="cdpr_stop_signal", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Restore the previous handlers and wake-up fd (idempotent per instance)."""
        self._done = True
        os.write(self._write, b"\0")  # ends the reader if no signal came
        if self._thread is not None:
            self._thread.join(1.0)
        signal.set_wakeup_fd(self._old_fd)
        for sig, handler in self._old.items():
            signal.signal(sig, handler)
        os.close(self._read)
        os.close(self._write)
