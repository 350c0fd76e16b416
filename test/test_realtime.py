"""cdpr_ros_common.realtime: the CPU wake-up latency request (PM QoS) the nodes hold."""

from __future__ import annotations

import os
import sys

from cdpr_ros_common.realtime import CpuLatencyHold


def test_the_request_is_a_native_int32_of_microseconds_held_until_closed(tmp_path):
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    for limit, want in ((0.0, 0), (2.5e-5, 25), (1.0, 1_000_000)):
        hold = CpuLatencyHold(limit, str(dev))
        assert hold.why == "" and hold.fd is not None
        assert dev.read_bytes()[-4:] == want.to_bytes(4, sys.byteorder, signed=True)
        fd = hold.fd
        hold.close()
        assert hold.fd is None
        try:  # closed: the kernel drops the request with the descriptor
            os.fstat(fd)
            raise AssertionError("descriptor still open")
        except OSError:
            pass


def test_an_unwritable_device_is_a_reason_not_an_error(tmp_path):
    hold = CpuLatencyHold(0.0, str(tmp_path / "missing" / "cpu_dma_latency"))
    assert hold.fd is None
    assert "not writable" in hold.why and "idle CPUs may wake late" in hold.why
    hold.close()  # harmless
