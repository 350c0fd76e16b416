"""cdpr_core.cell_plant: drive lag and rate limit, drum runaway, sensor noise, quantisation and
delay, each against an analytic reference."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cdpr_core.cell_plant import (
    CellParams,
    WinchCell,
    delay_steps,
    drive_step,
    efforts_from_tensions,
    tensions_from_efforts,
)
from cdpr_core.dynamics import break_cable, euler_cromer_step, initial_state
from cdpr_core.errors import InputError
from cdpr_core.forward_kinematics import cable_lengths
from cdpr_core.robot import Winch, load_robot, resolve_robot_file

DT = 0.001
QUIET = CellParams(tension_noise=0.0, encoder_resolution=0.0, velocity_noise=0.0, delay_steps=0)


@pytest.fixture(scope="module")
def robot():
    return load_robot(resolve_robot_file("paper_r2_frame"))


def test_step_response_is_the_analytic_first_order_lag() -> None:
    """f(t) = f_c + (f_0 - f_c) exp(-t / T) at every sample, rate limit not binding."""
    T, f0, fc = 0.005, np.array([5.0, 40.0]), np.array([30.0, 12.0])
    f = f0.copy()
    for k in range(1, 60):
        f = drive_step(f, fc, DT, T, 1e9)
        expect = fc + (f0 - fc) * math.exp(-k * DT / T)
        np.testing.assert_allclose(f, expect, rtol=1e-12, atol=1e-12)


def test_rate_limit_ramps_at_the_limit_then_joins_the_lag() -> None:
    r, T = 2000.0, 0.002  # 2 N per step; the lag alone asks ~39 N in the first step
    f = np.array([0.0])
    for k in range(1, 11):
        f = drive_step(f, [100.0], DT, T, r)
        assert f[0] == pytest.approx(2.0 * k, abs=1e-9)  # a ramp of r
    # near the command the lag's own change is below r dt: the analytic lag again
    near = drive_step(np.array([99.0]), [100.0], DT, T, r)
    assert near[0] == pytest.approx(100.0 - math.exp(-DT / T), abs=1e-12)
    # falling (no lag): at most r dt per step too, and never below 0
    g = drive_step(np.array([3.0]), [0.0], DT, 0.0, r)
    assert g[0] == pytest.approx(1.0)
    assert drive_step(g, [0.0], DT, 0.0, r)[0] == 0.0
    # a negative or NaN command is 0 N (cables cannot push)
    assert drive_step(np.array([1.0]), [-50.0], DT, 0.0, 1e9)[0] == 0.0
    assert drive_step(np.array([1.0]), [math.nan], DT, 0.0, 1e9)[0] == 0.0


def test_effort_conversion_is_virtual_work() -> None:
    ws = (Winch("a", 0.03, 1.0, 1, "drum_torque"), Winch("b", 0.05, 1.0, -1, "drum_torque"),
          Winch("c", 0.03, 1.0, 1, "load_cell"))  # fmt: skip
    f = np.array([10.0, 20.0, 30.0])
    e = efforts_from_tensions(ws, f)
    np.testing.assert_allclose(e, [-0.3, 1.0, 30.0])  # tau = -sign f r; load cell: f
    np.testing.assert_allclose(tensions_from_efforts(ws, e), f)
    np.testing.assert_allclose(tensions_from_efforts(None, f), f)


def test_intact_drums_follow_the_cable_lengths(robot) -> None:
    state = initial_state(robot, [0.4, 0.6], [0.2, -0.1])
    cell = WinchCell(robot, QUIET, robot.f_min, state)
    forces = np.full(robot.m, 12.0)
    for _ in range(50):
        state = euler_cromer_step(robot, state, cell.drive(forces, DT), DT)
        s = cell.sense(robot, state, DT)
    lengths = cable_lengths(robot, state.x)
    np.testing.assert_allclose(cell.lengths_of(s.position), lengths, atol=1e-12)
    # rate: central difference of the lengths along the (linear) motion x + v t
    h = 1e-6
    rate = (cable_lengths(robot, state.x + h * state.x_dot) -
            cable_lengths(robot, state.x - h * state.x_dot)) / (2 * h)  # fmt: skip
    r = np.array([w.length_per_rad for w in robot.winches])
    sign = np.array([w.sign for w in robot.winches])
    np.testing.assert_allclose(s.velocity, sign * rate / r, rtol=1e-6, atol=1e-9)
    # effort in N m: tau = -sign f r of the produced tension
    np.testing.assert_allclose(s.effort, -sign * cell.tension * r, rtol=1e-12)


def test_drives_start_holding_the_initial_tension(robot) -> None:
    state = initial_state(robot, [0.5, 0.5])
    cell = WinchCell(robot, QUIET, robot.f_min, state)
    s = cell.sense(robot, state, DT)
    r = np.array([w.length_per_rad for w in robot.winches])
    np.testing.assert_allclose(s.effort, -robot.f_min * r)  # sign +1: no slack cable at start


def test_broken_drum_runs_away_to_the_velocity_limit_in_I_v_over_tau(robot) -> None:
    """I q_ddot = tau: the limit v is reached after I v / |tau| (ceil to steps); a drive
    that held tension reels in (its cable length shrinks), the measured tension is 0."""
    p = replace(QUIET, drum_inertia=2e-4, drum_velocity_limit=50.0)
    state = initial_state(robot, [0.5, 0.5])
    cell = WinchCell(robot, p, robot.f_min, state)
    f = np.full(robot.m, 20.0)
    cell.set_tension(f)  # steady: the torque is constant
    tau = 20.0 * robot.winches[1].length_per_rad  # |tau| = f r = 0.6 N m
    state = break_cable(state, 1)
    l_start = cell.lengths_of(cell.q)[1]
    t_limit = p.drum_inertia * p.drum_velocity_limit / tau  # 16.7 ms
    speeds = []
    for _ in range(40):
        s = cell.sense(robot, state, DT)  # platform held still: only the drum moves
        speeds.append(abs(s.velocity[1]))
    reached = next(k for k, v in enumerate(speeds, start=1) if v >= p.drum_velocity_limit)
    assert reached == math.ceil(t_limit / DT - 1e-9)
    assert max(speeds) == pytest.approx(p.drum_velocity_limit)
    for k in range(1, reached):  # accelerating at tau / I
        assert speeds[k - 1] == pytest.approx(tau / p.drum_inertia * k * DT)
    # reeled in (shrinking) by r * integral of |q_dot| dt: 1.57 rad in 40 ms, 47 mm
    shrink = robot.winches[1].length_per_rad * sum(speeds) * DT
    assert shrink > 0.04
    assert cell.lengths_of(s.position)[1] == pytest.approx(l_start - shrink, abs=1e-12)
    assert s.effort[1] == 0.0 and np.all(s.effort[[0, 2, 3, 4]] < 0.0)


def test_locked_drum_of_a_broken_cable_stands(robot) -> None:
    state = break_cable(initial_state(robot, [0.5, 0.5]), 0)
    cell = WinchCell(robot, QUIET, np.full(robot.m, 20.0), state)
    q0 = cell.q[0]
    s = cell.sense(robot, state, DT, locked=True)
    assert s.velocity[0] == 0.0 and s.position[0] == q0


def test_noise_statistics_and_quantisation(robot) -> None:
    res = 2 * math.pi / 2**12
    p = CellParams(tension_noise=0.5, velocity_noise=0.02, encoder_resolution=res,
                   delay_steps=0, seed=7)  # fmt: skip
    state = initial_state(robot, [0.43, 0.57])
    cell = WinchCell(robot, p, np.full(robot.m, 10.0), state)
    n = 4000
    samples = [cell.sense(robot, state, DT) for _ in range(n)]
    r = np.array([w.length_per_rad for w in robot.winches])
    tension = np.array([-s.effort / r for s in samples])  # sign +1
    vel = np.array([s.velocity for s in samples])
    # mean within 4 standard errors, std within 4 of its standard error (~sigma/sqrt(2n))
    assert np.all(abs(tension.mean(axis=0) - 10.0) < 4 * 0.5 / math.sqrt(n))
    assert np.all(abs(tension.std(axis=0) - 0.5) < 4 * 0.5 / math.sqrt(2 * n))
    assert np.all(abs(vel.mean(axis=0)) < 4 * 0.02 / math.sqrt(n))
    assert np.all(abs(vel.std(axis=0) - 0.02) < 4 * 0.02 / math.sqrt(2 * n))
    pos = samples[0].position
    counts = pos / res
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)  # whole counts
    assert np.all(abs(pos - cell.q) <= res / 2 + 1e-15)  # nearest count
    # reproducible with the same seed, different with another
    again = WinchCell(robot, p, np.full(robot.m, 10.0), state).sense(robot, state, DT)
    np.testing.assert_array_equal(again.effort, samples[0].effort)
    other = WinchCell(robot, replace(p, seed=8), np.full(robot.m, 10.0), state)
    assert not np.array_equal(other.sense(robot, state, DT).effort, samples[0].effort)


@pytest.mark.parametrize("d", [0, 1, 3])
def test_delay_in_whole_steps(robot, d: int) -> None:
    """The sample of step k holds the drums of step k - d (the start's before that)."""
    state = initial_state(robot, [0.4, 0.5], [0.3, 0.1])
    cell = WinchCell(robot, replace(QUIET, delay_steps=d), robot.f_min, state)
    truth = [cable_lengths(robot, state.x)]
    got = []
    for _ in range(10):
        state = euler_cromer_step(robot, state, np.full(robot.m, 8.0), DT)
        truth.append(cable_lengths(robot, state.x))
        got.append(cell.lengths_of(cell.sense(robot, state, DT).position))
    for k, lengths in enumerate(got, start=1):
        np.testing.assert_allclose(lengths, truth[max(k - d, 0)], atol=1e-12)


def test_delay_rounding_and_bad_parameters() -> None:
    assert delay_steps(0.0014, 0.001) == 1 and delay_steps(0.0016, 0.001) == 2
    with pytest.raises(InputError):
        delay_steps(-0.001, 0.001)
    bad_values = [
        dict(drum_inertia=0.0), dict(tension_noise=-1.0), dict(delay_steps=-1),
        dict(drive_time_constant=math.nan), dict(drum_velocity_limit=math.inf),
    ]  # fmt: skip
    for bad in bad_values:
        with pytest.raises(InputError):
            CellParams(**bad)


def test_robot_without_winches_is_refused() -> None:
    from cdpr_core.robot import robot_from_dict

    rob = robot_from_dict(dict(name="sq", dof=2, base_anchors=[[0, 0], [1, 0], [1, 1], [0, 1]],
                               f_min=1, f_max=10, mass=1))  # fmt: skip
    with pytest.raises(InputError, match="no 'winches'"):
        WinchCell(rob, QUIET, rob.f_min, initial_state(rob, [0.5, 0.5]))
