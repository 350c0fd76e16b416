"""Start our nodes as separate processes on a private, localhost-only DDS domain.

What ``ros2 launch`` would do on a full Jazzy install; used by the demo, the loop benchmark
and the integration tests (this machine has no launch).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

__all__ = ["ROOT", "NodeProcess", "executable", "free_domain_id", "ros_env"]

ROOT = Path(__file__).resolve().parent.parent
_EXECUTABLES = {
    "sim_node": "cdpr_sim_node.node",
    "viz_node": "cdpr_viz_node.node",
    "force_node": "cdpr_force_node.node",
    "recorder": "cdpr_tools.recorder",
    "replay": "cdpr_tools.replay",
    "bagrecover": "cdpr_tools.bagrecover",
}


def free_domain_id(low: int = 101, high: int = 200) -> int:
    """A ROS_DOMAIN_ID for this run (random, so parallel runs rarely meet)."""
    return random.Random(os.getpid() ^ time.time_ns()).randint(low, high)


_DOMAIN_LOCKS = Path("/tmp/cdpr_ros_domains")


@contextlib.contextmanager
def reserve_domain(domains: Sequence[int], start: int = 0) -> Iterator[int | None]:
    """Hold a ROS_DOMAIN_ID of ``domains`` that no other process on this machine holds.

    A flock on /tmp/cdpr_ros_domains/<id>.lock reserves it (parallel test runs, demos);
    yields None when every domain is taken.
    """
    _DOMAIN_LOCKS.mkdir(exist_ok=True)
    for i in range(len(domains)):
        domain = domains[(start + i) % len(domains)]
        fd = os.open(_DOMAIN_LOCKS / f"{domain}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        try:
            yield domain
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
        return
    yield None


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """``argv[1:]`` split into (tool options, ``--ros-args … [--]`` sections).

    Unlike ``rclpy.utilities.remove_ros_args`` this keeps ``old:=new`` outside ``--ros-args``
    (rcl would take it for a deprecated remap rule) for the tool's own options.
    """
    cli: list[str] = []
    ros: list[str] = []
    in_ros = False
    for arg in argv[1:]:
        if arg == "--ros-args":
            in_ros = True
            ros.append(arg)
        elif in_ros:
            ros.append(arg)
            if arg == "--":
                in_ros = False
        else:
            cli.append(arg)
    return cli, ros


def ros_env(domain_id: int) -> dict[str, str]:
    """The environment of a child process: localhost-only discovery on its own domain."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONPATH"] = str(ROOT) + (
        os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else ""
    )
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def executable(name: str) -> list[str]:
    """The installed executable under lib/cdpr_control if colcon built it, else python -m."""
    installed = ROOT / "install" / "cdpr_control" / "lib" / "cdpr_control" / name
    if installed.exists():
        return [str(installed)]
    return [sys.executable, "-m", _EXECUTABLES[name]]


class NodeProcess:
    """A node in its own process group, its output in a log file; stopped with SIGINT."""

    def __init__(self, name: str, args: list[str], domain_id: int, log_dir: Path) -> None:
        log_dir.mkdir(parents=True, exist_ok=True)
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(
            executable(name) + args,
            env=ros_env(domain_id),
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )

    def running(self) -> bool:
        return self.proc.poll() is None

    def wait(self, timeout: float) -> int | None:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT (clean shutdown), then SIGKILL the group if it does not exit in time."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            if self.wait(timeout) is None:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._log.close()
        return int(self.proc.returncode)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")
