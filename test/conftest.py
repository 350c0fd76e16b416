"""Shared pytest fixtures."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from cdpr_tools.procs import reserve_domain

_domain_calls = [0]  # successive tests of one run start at different domains


def _domain_fixture(domains: range, monkeypatch: pytest.MonkeyPatch | None) -> Iterator[int]:
    start = os.getpid() * 7 + _domain_calls[0]
    _domain_calls[0] += 1
    with reserve_domain(domains, start) as domain:
        if domain is None:
            pytest.skip(f"no free ROS domain in {domains.start}..{domains.stop - 1}")
        if monkeypatch is not None:
            monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
            monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        yield domain


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A ROS_DOMAIN_ID (10..100) no other test on this machine holds; set in os.environ.

    Discovery stays on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST).
    """
    yield from _domain_fixture(range(10, 101), monkeypatch)


@pytest.fixture(scope="module")
def ros_domain_module() -> Iterator[int]:
    """A domain held for a whole test module (child processes get it via procs.ros_env)."""
    yield from _domain_fixture(range(101, 141), None)
