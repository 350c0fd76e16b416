"""Robot YAML files: the shipped robots load; malformed files fail at load time with a
ConfigError whose message names the offending key (and the file)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from cdpr_core.errors import ConfigError
from cdpr_core.geometry import structure_matrix
from cdpr_core.robot import (
    TENSION_SOURCES,
    Winch,
    cable_length_from_joint,
    joint_from_cable_length,
    load_robot,
    tension_from_effort,
)

ROBOT_DIR = Path(__file__).resolve().parents[1] / "config" / "robots"
SHIPPED = sorted(ROBOT_DIR.glob("*.yaml"))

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
    "base_anchors": [
        [-2, 1.5, 2],
        [2, 1.5, 2],
        [2, -1.5, 2],
        [-2, -1.5, 2],
        [-2, 1.5, 0],
        [2, 1.5, 0],
        [2, -1.5, 0],
        [-2, -1.5, 0],
    ],
    "platform_anchors": [[-0.06, 0.06, 0], [0.06, 0.06, 0], [0.06, -0.06, 0], [-0.06, -0.06, 0]]
    * 2,
    "f_min": 10.0,
    "f_max": 720.0,
    "mass": 25.0,
    "inertia": [[0.0352, 0, 0], [0, 0.0352, 0], [0, 0, 0.06]],
}


def _write(tmp_path: Path, data, name="robot.yaml") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def _variant(base: dict, **changes) -> dict:
    d = {k: v for k, v in base.items()}
    for k, v in changes.items():
        if v is _DROP:
            d.pop(k)
        else:
            d[k] = v
    return d


_DROP = object()


def test_there_are_shipped_robots():
    assert len(SHIPPED) >= 5


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_robot_loads_with_the_values_of_its_file(path):
    raw = yaml.safe_load(path.read_text())
    rob = load_robot(path)
    b = np.asarray(raw["base_anchors"], float)
    assert rob.name == raw["name"] and rob.dof == raw["dof"] == rob.n
    assert rob.m == b.shape[0]
    np.testing.assert_array_equal(rob.b, b)
    if "platform_anchors" in raw:
        np.testing.assert_array_equal(rob.p, np.asarray(raw["platform_anchors"], float))
    else:
        assert np.all(rob.p == 0.0)
    np.testing.assert_array_equal(rob.f_min, np.broadcast_to(raw["f_min"], (rob.m,)))
    np.testing.assert_array_equal(rob.f_max, np.broadcast_to(raw["f_max"], (rob.m,)))
    assert np.all(rob.f_min < rob.f_max) and rob.mass == raw["mass"] > 0
    # the structure matrix exists and has full rank at the centre of the workspace
    centre = np.zeros(rob.pose_size)
    ws = np.asarray(raw["workspace"], float)
    centre[: ws.shape[0]] = ws.mean(axis=1)
    AT = structure_matrix(rob, centre)
    assert AT.shape == (rob.n, rob.m)
    assert np.linalg.matrix_rank(AT) == min(rob.n, rob.m)


def test_paper_planar_3_is_paper_r1_frame_without_its_broken_cable():
    r4 = load_robot(ROBOT_DIR / "paper_r1_frame.yaml")
    r3 = load_robot(ROBOT_DIR / "paper_planar_3.yaml")
    np.testing.assert_array_equal(r3.b, r4.b[[0, 2, 3]])
    r5 = load_robot(ROBOT_DIR / "paper_r2_frame.yaml")
    r4b = load_robot(ROBOT_DIR / "paper_planar_4.yaml")
    np.testing.assert_array_equal(r4b.b, r5.b[[0, 2, 3, 4]])


def test_valid_minimal_files_load(tmp_path):
    rob = load_robot(_write(tmp_path, PLANAR))
    assert rob.m == 4 and rob.dof == 2
    np.testing.assert_array_equal(rob.gravity, [0.0, -9.81])
    rob6 = load_robot(_write(tmp_path, SPATIAL, "s.yaml"))
    assert rob6.m == 8 and rob6.dof == 6


BAD_PLANAR = [
    ("missing name", _variant(PLANAR, name=_DROP), "name"),
    ("missing dof", _variant(PLANAR, dof=_DROP), "dof"),
    ("missing base_anchors", _variant(PLANAR, base_anchors=_DROP), "base_anchors"),
    ("missing f_min", _variant(PLANAR, f_min=_DROP), "f_min"),
    ("missing f_max", _variant(PLANAR, f_max=_DROP), "f_max"),
    ("missing mass", _variant(PLANAR, mass=_DROP), "mass"),
    ("unknown key", _variant(PLANAR, colour="red"), "colour"),
    ("bad dof", _variant(PLANAR, dof=4), "dof"),
    (
        "anchors 3-D for planar",
        _variant(PLANAR, base_anchors=[[0, 0, 0], [1, 0, 0]]),
        "base_anchors",
    ),
    ("ragged anchors", _variant(PLANAR, base_anchors=[[0, 0], [1]]), "base_anchors"),
    ("empty anchors", _variant(PLANAR, base_anchors=[]), "base_anchors"),
    ("text anchors", _variant(PLANAR, base_anchors=[["a", 0], [1, 0]]), "base_anchors"),
    ("fmin == fmax", _variant(PLANAR, f_min=150.0), "f_min"),
    ("fmin > fmax", _variant(PLANAR, f_min=200.0), "f_min"),
    ("fmin > fmax one cable", _variant(PLANAR, f_min=[5, 5, 160, 5]), "f_min"),
    ("negative fmin", _variant(PLANAR, f_min=-1.0), "f_min"),
    ("fmax inf", _variant(PLANAR, f_max=float("inf")), "f_max"),
    ("mass zero", _variant(PLANAR, mass=0.0), "mass"),
    ("mass text", _variant(PLANAR, mass="heavy"), "mass"),
    (
        "coincident anchors",
        _variant(PLANAR, base_anchors=[[0, 0], [1, 0], [1, 0], [0, 1]]),
        "base_anchors",
    ),
    (
        "platform anchors on a point mass",
        _variant(PLANAR, platform_anchors=[[0.1, 0]] * 4),
        "platform_anchors",
    ),
    ("gravity wrong length", _variant(PLANAR, gravity=[0, 0, -9.81]), "gravity"),
    ("workspace ragged", _variant(PLANAR, workspace=[[0, 1], [0]]), "workspace"),
]


@pytest.mark.parametrize(
    ("data", "key"), [c[1:] for c in BAD_PLANAR], ids=[c[0] for c in BAD_PLANAR]
)
def test_bad_planar_file_fails_at_load_naming_the_key(tmp_path, data, key):
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError, match=key) as err:
        load_robot(path)
    assert str(path) in str(err.value)


NAN_CASES = [
    (
        "anchor",
        "base_anchors: [[0, 0], [1, .nan], [1, 1]]\nf_min: 1\nf_max: 2\nmass: 1\n",
        "base_anchors",
    ),
    ("f_min", "base_anchors: [[0, 0], [1, 0], [1, 1]]\nf_min: .nan\nf_max: 2\nmass: 1\n", "f_min"),
    ("f_max", "base_anchors: [[0, 0], [1, 0], [1, 1]]\nf_min: 1\nf_max: .nan\nmass: 1\n", "f_max"),
    ("mass", "base_anchors: [[0, 0], [1, 0], [1, 1]]\nf_min: 1\nf_max: 2\nmass: .nan\n", "mass"),
    (
        "gravity",
        "base_anchors: [[0, 0], [1, 0], [1, 1]]\nf_min: 1\nf_max: 2\nmass: 1\ngravity: [0, .nan]\n",
        "gravity",
    ),
]


@pytest.mark.parametrize(("text", "key"), [c[1:] for c in NAN_CASES], ids=[c[0] for c in NAN_CASES])
def test_nan_in_file_fails_at_load_naming_the_key(tmp_path, text, key):
    path = _write(tmp_path, "name: x\ndof: 2\n" + text)
    with pytest.raises(ConfigError, match=key):
        load_robot(path)


BAD_SPATIAL = [
    (
        "coincident base and platform anchors",
        _variant(
            SPATIAL,
            platform_anchors=[[-0.06, 0.06, 0]] * 8,
            base_anchors=[[-2, 1.5, 2]] * 2 + SPATIAL["base_anchors"][2:],
        ),
        "coincident",
    ),
    (
        "platform anchors wrong count",
        _variant(SPATIAL, platform_anchors=[[0, 0, 0]] * 7),
        "platform_anchors",
    ),
    ("platform anchors 2-D", _variant(SPATIAL, platform_anchors=[[0, 0]] * 8), "platform_anchors"),
    ("missing inertia", _variant(SPATIAL, inertia=_DROP), "inertia"),
    ("inertia wrong shape", _variant(SPATIAL, inertia=[1.0, 1.0, 1.0]), "inertia"),
    (
        "inertia not positive definite",
        _variant(SPATIAL, inertia=[[1, 0, 0], [0, -1, 0], [0, 0, 1]]),
        "inertia",
    ),
    (
        "inertia nan",
        _variant(SPATIAL, inertia=[[1, 0, 0], [0, float("nan"), 0], [0, 0, 1]]),
        "inertia",
    ),
]


@pytest.mark.parametrize(
    ("data", "key"), [c[1:] for c in BAD_SPATIAL], ids=[c[0] for c in BAD_SPATIAL]
)
def test_bad_spatial_file_fails_at_load_naming_the_key(tmp_path, data, key):
    with pytest.raises(ConfigError, match=key):
        load_robot(_write(tmp_path, data))


def test_same_base_anchor_with_different_platform_anchors_is_allowed(tmp_path):
    """Only base AND platform anchor together make two cables coincident."""
    data = _variant(SPATIAL, base_anchors=[[-2, 1.5, 2]] * 2 + SPATIAL["base_anchors"][2:])
    assert load_robot(_write(tmp_path, data)).m == 8


@pytest.mark.parametrize("text", ["name: x\n dof: [2\n", "", "- 1\n- 2\n"])
def test_unparsable_or_non_mapping_file_fails_at_load(tmp_path, text):
    with pytest.raises(ConfigError):
        load_robot(_write(tmp_path, text))


def test_missing_file_fails_with_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_robot(tmp_path / "nope.yaml")


WRONG_LIMIT_SHAPES = [
    ("f_min too short", _variant(PLANAR, f_min=[5.0, 5.0, 5.0]), "f_min"),
    ("f_max too long", _variant(PLANAR, f_max=[150.0] * 5), "f_max"),
    ("f_min matrix", _variant(PLANAR, f_min=[[5.0, 5.0], [5.0, 5.0]]), "f_min"),
    ("f_min text", _variant(PLANAR, f_min="abc"), "f_min"),
]


@pytest.mark.parametrize(
    ("data", "key"), [c[1:] for c in WRONG_LIMIT_SHAPES], ids=[c[0] for c in WRONG_LIMIT_SHAPES]
)
def test_force_limits_of_wrong_length_fail_naming_the_key(tmp_path, data, key):
    with pytest.raises(ConfigError, match=key):
        load_robot(_write(tmp_path, data))


# ---- winches -------------------------------------------------------------------------------
WINCH_LIST = [
    {"joint": f"w{i}", "drum_radius": 0.04, "length_at_zero": 0.7, "sign": 1} for i in range(4)
]


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_robot_has_a_winch_per_cable_zeroed_at_the_workspace_centre(path):
    rob = load_robot(path)
    assert rob.winches is not None and len(rob.winches) == rob.m
    assert len({w.joint for w in rob.winches}) == rob.m
    centre = np.zeros(rob.pose_size)
    centre[: rob.workspace.shape[0]] = rob.workspace.mean(axis=1)
    rho = np.linalg.norm(rob.b - centre[: rob.b.shape[1]] - rob.p, axis=1)  # zero rotation
    for w, length in zip(rob.winches, rho, strict=True):
        assert abs(w.length_at_zero - length) <= 0.0005
        assert 0.02 <= w.length_per_rad <= 0.06 and w.tension_source in TENSION_SOURCES


def test_subset_keeps_the_winches_of_the_kept_cables():
    r5 = load_robot(ROBOT_DIR / "paper_r2_frame.yaml")
    r4 = load_robot(ROBOT_DIR / "paper_planar_4.yaml")
    assert r5.subset([0, 2, 3, 4]).winches == r4.winches


def test_winches_as_a_list_and_as_defaults_with_overrides(tmp_path):
    rob = load_robot(_write(tmp_path, _variant(PLANAR, winches=WINCH_LIST)))
    assert [w.joint for w in rob.winches] == ["w0", "w1", "w2", "w3"]
    assert rob.winches[0] == Winch("w0", 0.04, 0.7, 1, "drum_torque")
    cables = [{"joint": f"w{i}", "length_at_zero": 0.5 + i} for i in range(4)]
    cables[2] |= {"length_per_rad": 0.01, "sign": -1, "tension_source": "load_cell"}
    section = {"defaults": {"drum_radius": 0.03}, "cables": cables}
    rob = load_robot(_write(tmp_path, _variant(PLANAR, winches=section)))
    assert rob.winches[0] == Winch("w0", 0.03, 0.5, 1, "drum_torque")
    assert rob.winches[2] == Winch("w2", 0.01, 2.5, -1, "load_cell")
    assert load_robot(_write(tmp_path, PLANAR)).winches is None


def _winches(**change):
    entries = [dict(e) for e in WINCH_LIST]
    for k, v in change.items():
        if v is _DROP:
            entries[2].pop(k)
        else:
            entries[2][k] = v
    return entries


@pytest.mark.parametrize(
    "section,match",
    [
        (WINCH_LIST[:3], "one entry per cable"),
        ("winch", "one entry per cable"),
        ({"cables": WINCH_LIST, "extra": 1}, "'winches' must be a list or a mapping"),
        ({"defaults": 3, "cables": WINCH_LIST}, "winches.defaults"),
        (_winches(joint=_DROP), r"winches\[2\]': missing key 'joint'"),
        (_winches(joint="w0"), r"joint name\(s\) \['w0'\]"),
        (_winches(joint=7), r"winches\[2\].joint"),
        (_winches(drum_radius=_DROP), "exactly one of 'drum_radius'"),
        (_winches(length_per_rad=0.04), "exactly one of 'drum_radius'"),
        (_winches(drum_radius=-0.04), r"winches\[2\].drum_radius' must be (a number )?> 0"),
        (_winches(drum_radius=".nan"), r"winches\[2\].drum_radius"),
        (_winches(length_at_zero=float("inf")), r"winches\[2\].length_at_zero"),
        (_winches(sign=0), r"winches\[2\].sign' must be \+1 or -1"),
        (_winches(tension_source="strain"), r"winches\[2\].tension_source"),
        (_winches(gear=3), r"winches\[2\]': unknown key"),
        ([1, 2, 3, 4], r"winches\[0\]' must be a mapping"),
    ],
)
def test_bad_winches_fail_at_load_naming_the_file_and_key(tmp_path, section, match):
    path = _write(tmp_path, _variant(PLANAR, winches=section))
    with pytest.raises(ConfigError, match=match) as err:
        load_robot(path)
    assert str(path) in str(err.value)


def test_joint_and_length_round_trip_and_tension_by_virtual_work():
    for w in (Winch("a", 0.04, 1.2, 1, "drum_torque"), Winch("b", 0.03, 0.4, -1, "drum_torque")):
        q = 3.7
        length = cable_length_from_joint(w, q)
        assert joint_from_cable_length(w, length) == pytest.approx(q, abs=1e-12)
        dq = 1e-3  # dl/dq by differences, then the drive's power balance tau dq + f dl = 0
        dl = cable_length_from_joint(w, q + dq) - length
        tau = -25.0 * dl / dq
        assert tension_from_effort(w, tau) == pytest.approx(25.0, rel=1e-9)
    assert tension_from_effort(Winch("c", 0.04, 1.0, -1, "load_cell"), 17.5) == 17.5


# Issue #14 B: values of the wrong type or shape, and robots that cannot run, fail at load
# with a ConfigError naming the key (they raised TypeError/ValueError or loaded silently).
BAD_TYPES = [
    ("dof list", _variant(PLANAR, dof=[2]), "dof"),
    ("dof bool", _variant(PLANAR, dof=True), "dof"),
    ("dof float", _variant(PLANAR, dof=2.5), "dof"),
    ("gravity text", _variant(PLANAR, gravity="down"), "gravity"),
    ("gravity bools", _variant(PLANAR, gravity=[True, False]), "gravity"),
    ("inertia text", _variant(SPATIAL, inertia="heavy"), "inertia"),
    ("inertia text planar body", {**_variant(PLANAR, dof=3), "inertia": "x"}, "inertia"),
    ("mass quoted", _variant(PLANAR, mass="1.0"), "mass"),
    ("mass bool", _variant(PLANAR, mass=True), "mass"),
    ("f_max list of text", _variant(PLANAR, f_max=["a"] * 4), "f_max"),
    ("anchors bools", _variant(PLANAR, base_anchors=[[True, False]] * 4), "base_anchors"),
    ("name number", _variant(PLANAR, name=3), "name"),
    ("description list", _variant(PLANAR, description=["a"]), "description"),
    ("fewer cables than dof", _variant(SPATIAL, base_anchors=SPATIAL["base_anchors"][:5],
                                       platform_anchors=SPATIAL["platform_anchors"][:5]),
     "base_anchors"),
    ("one cable planar", _variant(PLANAR, base_anchors=[[0.0, 0.0]]), "base_anchors"),
    ("workspace one row planar", _variant(PLANAR, workspace=[[0, 1]]), "workspace"),
    ("workspace three rows planar", _variant(PLANAR, workspace=[[0, 1]] * 3), "workspace"),
    ("workspace two rows spatial", _variant(SPATIAL, workspace=[[0, 1]] * 2), "workspace"),
    ("workspace empty box", _variant(PLANAR, workspace=[[0, 1], [1, 1]]), "workspace"),
    ("base_frame empty", _variant(PLANAR, base_frame=""), "base_frame"),
    ("base_frame number", _variant(PLANAR, base_frame=5), "base_frame"),
]  # fmt: skip


@pytest.mark.parametrize(("data", "key"), [c[1:] for c in BAD_TYPES], ids=[c[0] for c in BAD_TYPES])
def test_values_of_wrong_type_or_shape_fail_at_load_naming_the_key(tmp_path, data, key):
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError, match=key) as err:
        load_robot(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_unparsable_yaml_and_binary_files_fail_on_one_line(tmp_path):
    for text in ("name: x\ndof: [2\n  base: {\n", b"name: \xff\xfe\n"):
        path = tmp_path / "r.yaml"
        (path.write_bytes if isinstance(text, bytes) else path.write_text)(text)
        with pytest.raises(ConfigError) as err:
            load_robot(path)
        assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_base_frame_defaults_to_base_and_is_kept():
    from cdpr_core.robot import robot_from_dict

    assert robot_from_dict(PLANAR).base_frame == "base"
    assert robot_from_dict(_variant(PLANAR, base_frame="frame_b")).base_frame == "frame_b"


def test_maths_may_build_robots_with_fewer_cables_than_dof_but_files_may_not(tmp_path):
    """robot_from_dict (the kernels' tests) takes m < n; a robot file to run does not."""
    from cdpr_core.robot import robot_from_dict

    one = _variant(PLANAR, base_anchors=[[0.0, 0.0]])
    assert robot_from_dict(one).m == 1
    with pytest.raises(ConfigError, match="m >= n"):
        robot_from_dict(one, min_cables=True)
