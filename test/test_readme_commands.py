"""Issue #18: the README's robot-cell commands, run as printed.

The bash block of "Running on a robot cell" is read from README.md and executed line by
line: ``P=...`` assignments, ``ros2 run cdpr_control NAME ...`` (``&``: in the background),
``kill -INT %k``, ``ros2 bag info``. This machine has no ``ros2`` CLI, so ``ros2 run`` starts
the same installed executable (``procs.executable``) and ``ros2 bag info`` is ``baginfo``;
the setup lines (source, mkdir, cd, colcon, git) and ``ros2 launch`` are the only ones not
run. A checkout stands in for ``~/cdpr_ws/src/cdpr_control`` (a symlink), so the relative
paths resolve as on a cell.
"""

from __future__ import annotations

import glob
import os
import re
import shlex
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("cdpr_msgs")

import yaml

from cdpr_tools.bag import BagReader
from cdpr_tools.procs import ROOT, executable, ros_env

pytestmark = [pytest.mark.ros, pytest.mark.slow]

_SETUP = ("source", "mkdir", "cd", "colcon", "git")


def readme_cell_commands() -> list[str]:
    """The lines of the first bash block after the robot-cell heading."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Running on a robot cell", 1)[1]
    block = re.search(r"```bash\n(.*?)```", section, re.S)
    assert block, "no bash block in the robot-cell section"
    return [ln for ln in block[1].splitlines() if ln.strip()]


def test_readme_block_has_the_node_commands() -> None:
    lines = readme_cell_commands()
    runs = [ln for ln in lines if ln.startswith("ros2 run cdpr_control")]
    assert {shlex.split(ln)[3] for ln in runs} == {"recorder", "force_node", "sim_node"}


def _start(words: list[str], cwd: Path, domain: int, log: Path) -> subprocess.Popen:
    assert words[:3] == ["ros2", "run", "cdpr_control"], words
    out = log.open("w")
    return subprocess.Popen(
        executable(words[3]) + words[4:],
        cwd=cwd,
        env=ros_env(domain),
        stdout=out,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
    )


def test_readme_cell_commands_run_as_printed(ros_domain: int, tmp_path: Path) -> None:
    ws = tmp_path / "cdpr_ws"
    (ws / "src").mkdir(parents=True)
    (ws / "src" / "cdpr_control").symlink_to(ROOT)
    variables: dict[str, str] = {}
    jobs: list[tuple[str, subprocess.Popen, Path]] = []
    logs: dict[str, Path] = {}
    bag_info = ""
    try:
        for line in readme_cell_commands():
            words = shlex.split(line, comments=True)
            if not words or words[0] in _SETUP or words[:2] == ["ros2", "launch"]:
                continue
            if len(words) == 1 and re.fullmatch(r"[A-Za-z_]\w*=.*", words[0]):
                name, value = words[0].split("=", 1)
                variables[name] = value
                continue
            words = [re.sub(r"\$(\w+)", lambda m: variables[m[1]], w) for w in words]
            if words[:2] == ["ros2", "run"]:
                background = words[-1] == "&"
                words = words[:-1] if background else words
                log = tmp_path / f"{words[3]}.log"
                logs[words[3]] = log
                proc = _start(words, ws, ros_domain, log)
                if background:
                    jobs.append((words[3], proc, log))
                else:  # the foreground command: the sim, until its max_duration
                    assert proc.wait(timeout=240) == 0, log.read_text()
            elif words[:2] == ["kill", "-INT"]:
                for job in words[2:]:
                    name, proc, log = jobs[int(job.lstrip("%")) - 1]
                    proc.send_signal(signal.SIGINT)
                    assert proc.wait(timeout=30) == 0, f"{name}: {log.read_text()}"
            elif words[:3] == ["ros2", "bag", "info"]:
                (path,) = glob.glob(str(ws / words[3].replace("<timestamp>", "*")))
                info = subprocess.run(
                    [sys.executable, "-m", "cdpr_tools.baginfo", path],
                    cwd=ws, env=ros_env(ros_domain), capture_output=True, text=True, timeout=60,
                )  # fmt: skip
                assert info.returncode == 0, info.stderr
                bag_info = info.stdout
            else:
                pytest.fail(f"README command the test does not know how to run: {line}")
    finally:
        for _, proc, _ in jobs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
    sim = logs["sim_node"].read_text()
    assert re.search(r"outcome: goal \[0\.75, 0\.75\] m reached", sim), sim
    assert "no controller setpoint" not in sim
    assert "/cdpr/platform_state" in bag_info
    (bag_path,) = (ws / "bags").glob("cdpr_*.mcap")
    with BagReader(bag_path) as bag:
        run = bag.metadata["cdpr_run"]
        assert run["parameter_nodes_missing"] == "", run["parameter_nodes_missing"]
        params = yaml.safe_load(run["parameters"])
        assert set(params) == {"/cdpr_force_node", "/cdpr_sim_node"}
        assert bag.message_counts["/cdpr/winch_setpoint"] > 1000
