"""Shared pytest fixtures."""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

_DOMAIN_LOCK_DIR = Path("/tmp/cdpr_ros_domains")
_domain_calls = [0]  # successive tests of one run start at different domains


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A ROS_DOMAIN_ID (10..100) no other test on this machine holds; set in os.environ.

    A flock on /tmp/cdpr_ros_domains/<id>.lock reserves the domain across concurrent pytest
    runs; discovery stays on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST).
    """
    _DOMAIN_LOCK_DIR.mkdir(exist_ok=True)
    start = os.getpid() * 7 + _domain_calls[0]
    _domain_calls[0] += 1
    for i in range(91):
        domain = 10 + (start + i) % 91
        fd = os.open(_DOMAIN_LOCK_DIR / f"{domain}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        try:
            yield domain
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
        return
    pytest.skip("no free ROS domain in 10..100")
