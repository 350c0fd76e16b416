"""The break detector: debouncing and each kind of evidence on hand-made samples, then on
closed-loop runs of the simulator's dynamics (controller_step + euler_cromer_step) with
noisy tensions and lengths: a break is detected within the debounce window, a long intact
run gives no detection."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cdpr_core.break_detector import BreakDetector
from cdpr_core.controller import controller_step
from cdpr_core.distribution import ForceDistributor
from cdpr_core.dynamics import break_cable, euler_cromer_step, initial_state
from cdpr_core.errors import InputError
from cdpr_core.forward_kinematics import cable_lengths, deleted_residuals, forward_kinematics
from cdpr_core.robot import load_robot
from cdpr_core.wrench import FieldGains

ROBOTS = Path(__file__).resolve().parents[1] / "config" / "robots"
Z4 = np.zeros(4)
HIGH = np.full(4, 30.0)


def detector(debounce: int = 3) -> BreakDetector:
    return BreakDetector(4, tension_low=2.0, setpoint_high=10.0, residual_max=0.002,
                         runaway_rate=1.0, debounce=debounce)  # fmt: skip


@pytest.mark.parametrize(
    "kind,sample",
    [
        ("slack", dict(tensions=[30, 0.5, 30, 30])),
        ("length", dict(residuals=[0, -0.01, 0, 0])),
        ("runaway", dict(length_rates=[0, 3.0, 0, 0])),
    ],
)
def test_each_kind_of_evidence_detects_after_the_debounce(kind, sample):
    det = detector(debounce=3)
    args = dict(tensions=HIGH, setpoints=HIGH, residuals=Z4, length_rates=Z4) | sample
    assert det.update(**args) == [] and det.update(**args) == []
    (ev,) = det.update(**args)
    assert ev.cable == 1 and ev.kinds == (kind,) and ev.samples == 3
    assert det.update(**args) == []  # reported once


def test_a_clean_sample_resets_the_count():
    det = detector(debounce=3)
    slack = np.array([30, 0.5, 30, 30.0])
    for _ in range(10):
        assert det.update(slack, HIGH, Z4, Z4) == [] and det.update(slack, HIGH, Z4, Z4) == []
        assert det.update(HIGH, HIGH, Z4, Z4) == []


def test_low_tension_with_a_low_setpoint_is_no_evidence():
    det = detector(debounce=1)
    assert det.update([0.5] * 4, [5.0] * 4, Z4, Z4) == []


def test_nan_is_no_evidence_and_known_breaks_are_ignored():
    det = detector(debounce=1)
    nan = np.full(4, np.nan)
    assert det.update(nan, HIGH, nan, nan) == []
    intact = np.array([True, False, True, True])
    assert det.update([30, 0.0, 30, 30], HIGH, Z4, Z4, intact=intact) == []


def test_bad_arguments_are_errors():
    with pytest.raises(InputError, match="tension_low"):
        BreakDetector(4, tension_low=20.0, setpoint_high=10.0, residual_max=1, runaway_rate=1)
    with pytest.raises(InputError, match="residual_max"):
        BreakDetector(4, tension_low=2.0, setpoint_high=10.0, residual_max=0, runaway_rate=1)
    with pytest.raises(InputError, match="debounce"):
        BreakDetector(4, 2.0, 10.0, 0.01, 1.0, debounce=0)
    with pytest.raises(InputError, match="4 entries"):
        detector().update([1, 2, 3], HIGH, Z4, Z4)


DT = 0.0005  # the 2 kHz cycle [s]
SIGMA_F, SIGMA_L = 0.5, 2e-5  # tension [N] and length [m] noise of the joint states


def closed_loop(rob, steps: int, break_at: int | None, rng: np.random.Generator):
    """Run the controller and the plant at 2 kHz with the goal on a slow circle, feed the
    detector what a winch cell measures; return the (step, BreakEvidence) of each detection
    and the number of samples with any evidence (before the debounce).

    Measured: tension = applied force + N(0, SIGMA_F) (0 N + noise once broken); length
    = ||l_i|| + N(0, SIGMA_L), a broken cable's drum holds its length; the length rate by
    differences. The force node does not know of the break: its setpoints stay; the
    forward kinematics leaves a cable out once it is detected."""
    det = BreakDetector(rob.m, tension_low=2.0, setpoint_high=0.8 * float(rob.f_min.min()),
                        residual_max=2e-3, runaway_rate=1.0, debounce=4)  # fmt: skip
    dist = ForceDistributor(rob.n, rob.f_min, rob.f_max)
    centre = rob.workspace.mean(axis=1)
    x_start = np.zeros(rob.pose_size)
    x_start[: len(centre)] = centre
    state, gains = initial_state(rob, x_start), FieldGains()
    x_fk, held, last = x_start.copy(), None, None
    hits, evidence = [], 0
    for k in range(steps):
        goal = x_start.copy()
        goal[:2] += 0.1 * np.array([np.cos(k * DT), np.sin(k * DT)])
        res, _ = controller_step(rob, dist, state.x, state.x_dot, goal, gains)
        if k == break_at:
            state = break_cable(state, 1)
        state = euler_cromer_step(rob, state, res.forces, DT)
        lengths = cable_lengths(rob, state.x) + rng.normal(0.0, SIGMA_L, rob.m)
        if not state.intact[1]:
            held = lengths[1] if held is None else held
            lengths[1] = held
        tension = state.applied_forces + rng.normal(0.0, SIGMA_F, rob.m)
        known = ~det.detected  # a detected break leaves the fit (and the detector)
        fk = forward_kinematics(rob, lengths, x_fk, known)
        assert fk.converged or break_at is not None, fk.reason
        x_fk = fk.x
        rate = np.zeros(rob.m) if last is None else (lengths - last) / DT
        last = lengths
        e = deleted_residuals(rob, fk.x, fk.residual, known)
        seen = det.evidence(tension, res.forces, e, rate)
        evidence += int(np.logical_or.reduce(list(seen.values())).any())
        hits += [(k, ev) for ev in det.update(tension, res.forces, e, rate, known)]
    return hits, evidence


@pytest.mark.parametrize("name", ["paper_r2_frame", "ipanema1"])
def test_simulated_break_is_detected_within_the_debounce_window(name):
    rob, rng = load_robot(ROBOTS / f"{name}.yaml"), np.random.default_rng(7)
    hits, _ = closed_loop(rob, 300, break_at=200, rng=rng)
    assert hits, "break not detected"
    k, ev = hits[0]
    assert ev.cable == 1 and "slack" in ev.kinds
    assert (k - 200 + 1) * DT <= 4 * DT <= 0.005  # 4 samples = 2 ms after the break
    assert all(e.cable == 1 for _, e in hits)


def test_no_evidence_at_all_in_a_long_noisy_intact_run():
    """4 000 samples = 2 s at 2 kHz with moving goal (the 10 min goal is the demo's): the
    thresholds sit > 6 sigma from the noise (tension 2 N vs >= 5 N - N(0, 0.5 N); length
    2 mm vs deleted residuals of std <= sigma / sqrt(0.05) = 0.09 mm; rate 1 m/s vs
    sqrt(2) sigma / dt = 0.06 m/s), so not even one sample shows evidence."""
    rob, rng = load_robot(ROBOTS / "paper_r2_frame.yaml"), np.random.default_rng(8)
    assert closed_loop(rob, 4_000, break_at=None, rng=rng) == ([], 0)
