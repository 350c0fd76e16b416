"""Loss accounting of the recorder: the counter of each counted stream, read from its CDR
bytes without decoding the message, and the gaps between consecutive counters.

Counted: ``WinchSetpoint.cycle`` and ``PlatformState.step``. The effort array carries no
counter (its layout is the winches' business: a consumer that honours ``data_offset`` would
read past the data), so it is counted against the setpoint cycles it was published with
(:func:`paired_missing`). A full decode costs 0.2-3 ms per message in rclpy
on a loaded machine; walking to the counter costs a few struct reads.

The walk follows the .msg fields in order with XCDR1 alignment (relative to the end of the
4-byte encapsulation header); ``test/test_bag_damage.py`` checks it against
``rclpy.serialization.deserialize_message``.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["COUNTED", "GapCount", "paired_missing", "setpoint_cycle", "state_step"]


class _Walk:
    __slots__ = ("b", "e", "p")

    def __init__(self, b: bytes) -> None:
        self.b = b
        self.e = "<" if b[1] & 1 else ">"  # encapsulation 0x0001 CDR_LE, 0x0000 CDR_BE
        self.p = 4

    def align(self, n: int) -> None:
        self.p += -(self.p - 4) % n

    def u32(self) -> int:
        self.align(4)
        (v,) = struct.unpack_from(self.e + "I", self.b, self.p)
        self.p += 4
        return int(v)

    def u64(self) -> int:
        self.align(8)
        (v,) = struct.unpack_from(self.e + "Q", self.b, self.p)
        self.p += 8
        return int(v)

    def skip(self, size: int, align: int = 1) -> None:
        self.align(align)
        self.p += size

    def string(self) -> None:
        n = self.u32()  # not "self.p += self.u32()": that adds to p as it was before
        self.p += n

    def seq(self, size: int) -> None:
        n = self.u32()
        if n:
            self.skip(n * size, size)

    def header(self) -> None:  # std_msgs/Header: stamp (int32, uint32), frame_id
        self.skip(8, 4)
        self.string()


def setpoint_cycle(cdr: bytes) -> int:
    """``cycle`` of a ``cdpr_msgs/WinchSetpoint``."""
    w = _Walk(cdr)
    w.header()
    w.skip(8, 4)  # state_stamp
    w.seq(8)  # forces
    w.seq(1)  # cable_active
    w.skip(1)  # method
    w.string()  # method_name
    w.skip(1)  # wrench_met
    w.seq(8)  # desired_wrench
    w.seq(8)  # achieved_wrench
    w.skip(16, 8)  # residual_norm, compute_time
    return w.u64()


def state_step(cdr: bytes) -> int:
    """``step`` of a ``cdpr_msgs/PlatformState``."""
    w = _Walk(cdr)
    w.header()
    w.skip(19 * 8, 8)  # pose (3 + 4), twist (6), accel (6) float64
    w.seq(8)  # rpy
    w.seq(8)  # rpy_rate
    w.skip(1)  # dof
    w.seq(1)  # cable_intact
    w.seq(8)  # applied_forces
    return w.u64()


@dataclass
class GapCount:
    """Consecutive counters of one stream: how many came, and how many are missing between
    them (``modulus``: the counter wraps, e.g. 2^32 for the effort arrays)."""

    modulus: int = 0
    received: int = 0
    first: int = -1
    last: int = -1
    gaps: int = 0
    missing: int = 0
    backwards: int = 0  # a counter not above the previous one (restart, reordering)
    unreadable: int = 0

    def feed(self, value: int) -> None:
        """Count one counter value."""
        self.received += 1
        if self.last < 0:
            self.first = self.last = value
            return
        step = value - self.last
        if self.modulus:
            step %= self.modulus
            if step > self.modulus // 2:
                step -= self.modulus
        if step > 1:
            self.gaps += 1
            self.missing += step - 1
        elif step <= 0:
            self.backwards += 1
        self.last = value

    def summary(self) -> str:
        """``received N, missing M in G gaps`` (+ backwards, unreadable when any)."""
        text = f"received {self.received}, missing {self.missing} in {self.gaps} gaps"
        if self.backwards:
            text += f", {self.backwards} backwards"
        if self.unreadable:
            text += f", {self.unreadable} unreadable"
        return text


# topic type -> (counter reader, modulus)
COUNTED: dict[str, tuple[Callable[[bytes], int], int]] = {
    "cdpr_msgs/msg/WinchSetpoint": (setpoint_cycle, 0),
    "cdpr_msgs/msg/PlatformState": (state_step, 0),
}


def paired_missing(received: int, setpoints: GapCount) -> int:
    """Arrays published one per setpoint (the effort commands) missing over the setpoint
    cycles this recording spans: the span minus what came (>= 0). It includes the cycles
    before the effort reader matched, which may be later than the setpoint reader (beside
    two CPU hogs: 0-10 cycles, i.e. <= 5 ms at 2 kHz, in 7 runs); nothing tells those apart
    from arrays lost later but the content (``test_integration`` pairs them by value)."""
    if setpoints.received == 0:
        return 0
    span = setpoints.last - setpoints.first + 1
    return max(span - received, 0)
