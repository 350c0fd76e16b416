"""Real-time settings of the nodes' threads: CPU affinity (what ``taskset`` does, from inside
the process), SCHED_FIFO priorities and kernel thread names.

A robot cell keeps its real-time loop on a core of its own (isolcpus/taskset); these
helpers let the params YAML say so: the force node's loop thread on one CPU, every other
thread of the three nodes on the others. A CPU the machine does not have is reported, not
fatal (as SCHED_FIFO without rtprio rights).
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Sequence
from typing import Any

__all__ = [
    "CpuLatencyHold", "check_cpus", "middleware_threads", "name_thread", "pin_process",
    "pin_thread", "set_fifo",
]  # fmt: skip

_PM_QOS = "/dev/cpu_dma_latency"  # the kernel's CPU wake-up latency request (PM QoS)


def check_cpus(value: Any) -> str | None:
    """Why an affinity parameter value is unacceptable (None: unset, or CPU indices >= 0)."""
    if value is None:
        return None
    cpus = list(value)
    if not cpus:
        return "a CPU list must name at least one CPU (leave it unset for all CPUs)"
    if any(not isinstance(c, int) or c < 0 for c in cpus):
        return f"CPU indices must be integers >= 0, got {cpus}"
    return None


def name_thread(name: str) -> None:
    """Give the calling thread its kernel name (``top -H``, ``ps -L``, ftrace; at most 15
    bytes): Python 3.11's thread names are not the kernel's."""
    try:
        with open(f"/proc/self/task/{threading.get_native_id()}/comm", "w") as f:
            f.write(name[:15])
    except OSError:
        pass  # no procfs: only cosmetic


def pin_thread(cpus: Sequence[int]) -> str | None:
    """Pin the calling thread to ``cpus``; returns why it could not, or None."""
    try:
        os.sched_setaffinity(0, set(cpus))
    except (OSError, ValueError, AttributeError) as err:
        return f"CPUs {list(cpus)} not usable ({err}); all CPUs"
    return None


def pin_process(cpus: Sequence[int]) -> str | None:
    """Pin every thread of this process to ``cpus`` (threads created later inherit the
    affinity of the thread that creates them); returns why it could not, or None."""
    try:
        for tid in os.listdir("/proc/self/task"):
            os.sched_setaffinity(int(tid), set(cpus))
    except (OSError, ValueError, AttributeError) as err:
        return f"CPUs {list(cpus)} not usable ({err}); all CPUs"
    return None


def middleware_threads(prefixes: Sequence[str] = ("dds.shm.", "dds.udp.")) -> list[int]:
    """Thread ids of this process's middleware receive threads (Fast DDS names them
    dds.shm.<port> / dds.udp.<port>; the shared-memory watchdog is left out)."""
    tids = []
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                name = f.read().strip()
        except OSError:
            continue
        if name.startswith(tuple(prefixes)) and not name.endswith("wdog"):
            tids.append(int(tid))
    return tids


def set_fifo(tids: Sequence[int], priority: int) -> str | None:
    """SCHED_FIFO ``priority`` for the threads ``tids``; returns why not, or None."""
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as err:
        return f"SCHED_FIFO {priority} not allowed ({err}); normal priority"
    return None


class CpuLatencyHold:
    """Hold a CPU wake-up latency limit [s] for as long as this object lives (closed).

    The kernel's PM QoS request (``/dev/cpu_dma_latency``, as cyclictest holds it): no idle
    state slower to leave than ``limit`` is entered; 0 keeps idle CPUs polling. A sleeping
    real-time thread then wakes on time: on this VM (cpuidle haltpoll) a thread sleeping to
    500 us deadlines woke > 250 us late 4-18 % of the time with halted vCPUs and 0.06-0.08 %
    with the request held (/tmp measurements of 2026-12-21, docs/performance.md). The
    request is system-wide and costs power while held. ``why`` says why it is not held
    (no such device, no permission), or is "".
    """

    def __init__(self, limit: float, device: str = _PM_QOS) -> None:
        self.fd: int | None = None
        self.why = ""
        self.microseconds = max(0, min(round(limit * 1e6), 2**31 - 1))
        try:
            fd = os.open(device, os.O_WRONLY)
        except OSError as err:
            self.why = f"{device} not writable ({err.strerror}); idle CPUs may wake late"
            return
        try:  # the device takes a native 32-bit integer [us]
            os.write(fd, self.microseconds.to_bytes(4, sys.byteorder, signed=True))
        except OSError as err:
            os.close(fd)
            self.why = f"{device} refused {self.microseconds} us ({err.strerror})"
            return
        self.fd = fd

    def close(self) -> None:
        """Release the request (the kernel also drops it when the process ends)."""
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None
