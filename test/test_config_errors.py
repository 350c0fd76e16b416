"""Every bad configuration ends a node with exit 2 and one line naming the file, the key and
the reason, never a traceback (issue #14 B): bad robot files, bad or missing params files,
unknown parameter names, wrong parameter types. Real processes of the installed
executables, started all at once (a few at a time) and judged case by case."""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import yaml

from cdpr_tools.procs import NodeProcess

PLANAR = {
    "name": "sq",
    "dof": 2,
    "base_anchors": [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
    "f_min": 5.0,
    "f_max": 150.0,
    "mass": 1.0,
}
SPATIAL = {
    "name": "sp",
    "dof": 6,
    "base_anchors": [[-2, 1.5, 2], [2, 1.5, 2], [2, -1.5, 2], [-2, -1.5, 2],
                     [-2, 1.5, 0], [2, 1.5, 0], [2, -1.5, 0], [-2, -1.5, 0]],
    "f_min": 10.0,
    "f_max": 720.0,
    "mass": 25.0,
    "inertia": [[0.0352, 0, 0], [0, 0.0352, 0], [0, 0, 0.06]],
}  # fmt: skip


def _robot(base: dict, **changes) -> str:
    return yaml.safe_dump({**base, **changes})


# (id, robot file text or bytes, words the error line must contain)
BAD_ROBOTS = [
    ("gravity text", _robot(PLANAR, gravity="down"), ["gravity"]),
    ("gravity text list", _robot(PLANAR, gravity=["a", "b"]), ["gravity"]),
    ("inertia text", _robot(SPATIAL, inertia="heavy"), ["inertia"]),
    ("inertia ragged", _robot(SPATIAL, inertia=[[1, 0], [0, 1, 0]]), ["inertia"]),
    ("dof list", _robot(PLANAR, dof=[2]), ["dof"]),
    ("dof text", _robot(PLANAR, dof="two"), ["dof"]),
    ("dof bool", _robot(PLANAR, dof=True), ["dof"]),
    (
        "fewer cables than dof",
        _robot(SPATIAL, base_anchors=SPATIAL["base_anchors"][:5]),
        ["base_anchors", "m >= n"],
    ),
    ("one cable planar", _robot(PLANAR, base_anchors=[[0.0, 0.0]]), ["base_anchors"]),
    ("workspace one row", _robot(PLANAR, workspace=[[0, 1]]), ["workspace"]),
    ("workspace min > max", _robot(PLANAR, workspace=[[1, 0], [0, 1]]), ["workspace"]),
    ("workspace text", _robot(PLANAR, workspace="box"), ["workspace"]),
    ("mass bool", _robot(PLANAR, mass=True), ["mass"]),
    ("mass quoted", _robot(PLANAR, mass="1.0"), ["mass"]),
    ("mass list", _robot(PLANAR, mass=[1.0]), ["mass"]),
    ("anchors text", _robot(PLANAR, base_anchors="corners"), ["base_anchors"]),
    ("anchors mapping", _robot(PLANAR, base_anchors={"a": 1}), ["base_anchors"]),
    ("f_max overflow", _robot(PLANAR).replace("f_max: 150.0", "f_max: " + "9" * 400), ["f_max"]),
    ("f_min null", _robot(PLANAR, f_min=None), ["f_min"]),
    ("name list", _robot(PLANAR, name=[1]), ["name"]),
    ("base_frame spaces", _robot(PLANAR, base_frame="my base"), ["base_frame"]),
    ("unknown key", _robot(PLANAR, winch_radius=0.1), ["winch_radius"]),
    ("not yaml", "name: x\ndof: [2\n  base: {\n", ["not valid YAML"]),
    ("not utf8", b"name: \xff\xfe\n", ["UTF-8"]),
    ("empty", "", ["mapping"]),
    ("a list", "- 1\n- 2\n", ["mapping"]),
]

# (id, node, params file text (None: no file), extra args, words the error line must contain)
BAD_PARAMS = [
    (
        "force unparsable",
        "force_node",
        "cdpr_force_node:\n  ros__parameters:\n    p: [1,\n",
        [],
        ["params file"],
    ),
    ("force no ros__parameters", "force_node", "cdpr_force_node:\n  p: 5.0\n", [], ["params file"]),
    ("force params not a mapping", "force_node", "- 1\n- 2\n", [], ["params file"]),
    (
        "force unknown name",
        "force_node",
        "cdpr_force_node:\n  ros__parameters:\n    zetaa: 1.0\n    Dpp: 2.0\n",
        [],
        ["params file", "unknown parameter", "zetaa", "Dpp"],
    ),
    (
        "force wrong type",
        "force_node",
        "cdpr_force_node:\n  ros__parameters:\n    p: fast\n",
        [],
        ["params file", "'p'"],
    ),
    (
        "force goal scalar",
        "force_node",
        "cdpr_force_node:\n  ros__parameters:\n    goal_pose: 5.0\n",
        [],
        ["goal_pose"],
    ),
    (
        "force p zero",
        "force_node",
        "cdpr_force_node:\n  ros__parameters:\n    p: 0.0\n",
        [],
        ["p must be > 0.0, got 0.0"],
    ),
    (
        "force frame with space",
        "force_node",
        "cdpr_force_node:\n  ros__parameters:\n    expected_frame_id: 'a b'\n",
        [],
        ["expected_frame_id"],
    ),
    (
        "force missing file",
        "force_node",
        None,
        ["--params-file", "/nonexistent/p.yaml"],
        ["/nonexistent/p.yaml"],
    ),
    (
        "force unknown -p",
        "force_node",
        None,
        ["-p", "stale_timeoutt:=0.1"],
        ["unknown parameter", "stale_timeoutt"],
    ),
    (
        "sim step_size text",
        "sim_node",
        "cdpr_sim_node:\n  ros__parameters:\n    step_size: fast\n",
        [],
        ["params file", "step_size"],
    ),
    (
        "sim unknown name",
        "sim_node",
        "cdpr_sim_node:\n  ros__parameters:\n    brake_time: 1.0\n",
        [],
        ["unknown parameter", "brake_time"],
    ),
    (
        "sim unparsable",
        "sim_node",
        "cdpr_sim_node: {ros__parameters: {step_size: [}\n",
        [],
        ["params file"],
    ),
    (
        "sim missing file",
        "sim_node",
        None,
        ["--params-file", "/nonexistent/s.yaml"],
        ["/nonexistent/s.yaml"],
    ),
    (
        "recorder missing file",
        "recorder",
        None,
        ["--params-file", "/nonexistent/r.yaml"],
        ["/nonexistent/r.yaml"],
    ),
    ("recorder unparsable", "recorder", "cdpr_recorder: [\n", [], ["params file"]),
]

_SIM_ROBOT_CASES = {"gravity text", "dof list", "fewer cables than dof", "workspace one row"}
_PARALLEL = 4


def _cases(root: Path, write: bool = True) -> dict[str, tuple[str, list[str], list[str]]]:
    """id -> (executable, arguments, words); ``write``: write the files into ``root``."""
    cases = {}
    for cid, text, words in BAD_ROBOTS:
        path = root / f"robot_{len(cases)}.yaml"
        if write:
            (path.write_bytes if isinstance(text, bytes) else path.write_text)(text)
        cases[f"force: {cid}"] = ("force_node", ["-p", f"robot_file:={path}"], [str(path), *words])
        if cid in _SIM_ROBOT_CASES:
            cases[f"sim: {cid}"] = ("sim_node", ["-p", f"robot_file:={path}"], [str(path), *words])
    for cid, exe, text, extra, words in BAD_PARAMS:
        args = list(extra)
        if text is not None:
            path = root / f"params_{len(cases)}.yaml"
            if write:
                path.write_text(text)
            args = ["--params-file", str(path), *args]
            words = [str(path), *words]
        cases[cid] = (exe, args, words)
    return cases


@pytest.fixture(scope="module")
def outcomes(ros_domain_module, tmp_path_factory) -> dict[str, tuple[int | None, str, list]]:
    """Run every case once: id -> (exit code, output, words)."""
    root = tmp_path_factory.mktemp("bad_config")
    cases = _cases(root)

    def run(item):
        cid, (exe, args, words) = item
        if exe == "recorder":
            args = ["--output", str(root / f"{len(cid)}.mcap"), "--ros-args", *args]
        else:
            args = ["--ros-args", *args]
        proc = NodeProcess(
            exe, args, ros_domain_module, root / cid.replace(" ", "_").replace(":", "")
        )
        code = proc.wait(60.0)
        proc.stop()
        return cid, (code, proc.log(), words)

    t0 = time.monotonic()
    with ThreadPoolExecutor(_PARALLEL) as pool:
        result = dict(pool.map(run, cases.items()))
    print(f"{len(result)} bad configurations in {time.monotonic() - t0:.1f} s")
    return result


_IDS = sorted(_cases(Path("unused"), write=False))


@pytest.mark.parametrize("cid", _IDS)
def test_bad_configuration_exits_2_with_one_line(outcomes, cid):
    code, log, words = outcomes[cid]
    assert "Traceback" not in log, log
    assert code == 2, log
    lines = [line for line in log.splitlines() if "bad configuration" in line]
    assert len(lines) == 1, log
    assert "FATAL" in lines[0]
    for word in words:
        assert word in lines[0], (word, log)
    assert " -," not in lines[0]  # no stray unit "-"


def test_check_value_names_no_unit_for_unitless_parameters():
    """'p must be > 0.0 -, got 0.0': the unit '-' (or none) is left out of the reason."""
    from cdpr_ros_common.ros_params import ParamSpec, check_value

    p = ParamSpec("p", "double", 20.0, "exponent", unit="-", low=0.0, low_open=True)
    assert check_value(p, 0.0) == "p must be > 0.0, got 0.0"
    q = ParamSpec("q", "double", 1.0, "step", unit="", low=1.0, high=2.0)
    assert check_value(q, 3.0) == "q must be <= 2.0, got 3.0"
    assert check_value(q, float("nan")) == "q must be a finite number, got nan"
    f = ParamSpec("f", "double", 1.0, "force", unit="N", low=0.0)
    assert check_value(f, -1.0) == "f must be >= 0.0 N, got -1.0"
