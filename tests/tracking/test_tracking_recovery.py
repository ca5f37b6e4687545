"""Lateral recovery after a spin (beyond the thesis, ``TrackingParams.recovery_*``).

The spinning gait does not turn exactly about the CoG (up to ~30 mm on the EXP-4 replica), and
the thesis's crab law then closes the gap along the swath at ė = −V sin(Kp_α e): 5 mm/s at
0.02 m with Kp_α = 0.005 /mm. The recovery rule walks straight sideways to the line first.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_server.gait.types import GaitMode
from robot_server.tracking import PathTracker, TrackingParams

DT = 0.1
EAST = [(0.0, 0.0), (2.0, 0.0)]
THESIS = TrackingParams(recovery_enter_m=0.0)


def motion_direction(yaw: float, crab: float) -> float:
    """World direction [rad] of the body's motion (``GaitCommand``: φ + α)."""
    return math.remainder(yaw + crab, 2 * math.pi)


def test_recovery_is_on_by_default_and_off_gives_the_thesis_law() -> None:
    assert TrackingParams().recovery_enter_m == pytest.approx(0.01)
    tr = PathTracker(EAST, THESIS)
    assert tr.step(0.0, 0.02, math.radians(6), DT).command.mode is GaitMode.SPIN
    eps = math.radians(4.9)
    out = tr.step(0.0, 0.02, eps, DT)
    # (7.5) with erratum 9: α = −Kp_α e − ε, at V_CHN, sweeping.
    assert out.command.mode is GaitMode.CRAB and out.sweeping
    assert out.command.crab_angle == pytest.approx(-5.0 * 0.02 - eps)
    assert out.command.speed == 0.05


@pytest.mark.parametrize("e", [0.02, -0.015])
def test_after_a_spin_a_large_gap_is_walked_straight_sideways(e: float) -> None:
    tr = PathTracker(EAST, TrackingParams())
    assert tr.step(0.0, e, math.radians(-8), DT).command.mode is GaitMode.SPIN
    yaw = math.radians(-4.5)
    out = tr.step(0.0, e, yaw, DT)
    c = out.command
    assert c.mode is GaitMode.CRAB and c.speed == 0.05
    # Toward the line (−y when left of it), perpendicular to the swath: not sweeping.
    assert motion_direction(yaw, c.crab_angle) == pytest.approx(-math.copysign(math.pi / 2, e))
    assert not out.sweeping
    assert c.yaw_rate == pytest.approx(-0.2 * yaw)  # the heading keeps converging (7.3)
    # Close to the line the step is cut so that one tick does not cross it.
    near = tr.step(0.0, math.copysign(0.004, e), 0.0, DT)
    assert near.command.speed == pytest.approx(0.04) and not near.sweeping
    # Below recovery_exit_m the crab law takes over and the swath is swept.
    out = tr.step(0.0, math.copysign(0.002, e), 0.0, DT)
    assert out.sweeping
    assert out.command.crab_angle == pytest.approx(-5.0 * math.copysign(0.002, e))


def test_no_recovery_without_a_spin_or_below_the_threshold() -> None:
    # Thesis case 3: a lateral kick at constant heading is closed by the crab law.
    out = PathTracker(EAST, TrackingParams()).step(0.0, 0.02, 0.0, DT)
    assert out.sweeping and out.command.crab_angle == pytest.approx(-0.1)
    tr = PathTracker(EAST, TrackingParams())
    tr.step(0.0, 0.008, math.radians(10), DT)  # spin
    out = tr.step(0.0, 0.008, math.radians(4), DT)
    assert out.sweeping and out.command.crab_angle == pytest.approx(-0.04 - math.radians(4))


def test_a_smaller_approach_angle_advances_and_sweeps() -> None:
    tr = PathTracker(EAST, TrackingParams(recovery_approach=math.radians(60)))
    tr.step(0.0, 0.03, math.radians(7), DT)
    out = tr.step(0.0, 0.03, 0.0, DT)
    assert out.sweeping
    assert motion_direction(0.0, out.command.crab_angle) == pytest.approx(math.radians(-60))


def fly_spin_drift(params: TrackingParams, drift_m_per_rad: float) -> dict[str, np.ndarray]:
    """Ideal omnidirectional body whose spinning gait moves the CoG left (+y) by
    ``drift_m_per_rad`` per radian turned (what the real gait does, ~28 mm per 90°); it starts
    at the swath start facing north, so it spins −90° first."""
    tr = PathTracker(EAST, params)
    x, y, yaw = 0.0, 0.0, math.pi / 2
    rows = []
    for _ in range(int(120 / DT)):
        out = tr.step(x, y, yaw, DT)
        c = out.command
        if c.mode is GaitMode.SPIN:
            y += drift_m_per_rad * abs(c.yaw_rate) * DT
        else:
            x += c.speed * math.cos(yaw + c.crab_angle) * DT
            y += c.speed * math.sin(yaw + c.crab_angle) * DT
        yaw += c.yaw_rate * DT
        rows.append((out.lateral_error, out.sweeping, c.mode is GaitMode.SPIN))
        if out.done:
            break
    e, sweeping, spin = (np.asarray(v) for v in zip(*rows, strict=True))
    return {"e": e, "sweeping": sweeping.astype(bool), "spin": spin.astype(bool),
            "done": np.asarray(out.done)}


def test_spin_drift_breaks_the_2cm_budget_with_the_thesis_law_not_with_recovery() -> None:
    drift = 0.028 / (math.pi / 2)
    thesis = fly_spin_drift(THESIS, drift)
    ours = fly_spin_drift(TrackingParams(), drift)
    for r in (thesis, ours):
        assert bool(r["done"])
        assert abs(r["e"][np.argmin(r["spin"])]) > 0.02  # the spin left a > 2 cm gap
    # Thesis: ė = −V sin(Kp_α e) → 28 → 20 mm takes ln(1.4)/Kp_α = 0.067 m ≈ 1.3 s of sweeping.
    over = np.abs(thesis["e"][thesis["sweeping"]]) > 0.02
    assert 10 <= over.sum() <= 16
    # Recovery: nothing swept until the gap is below recovery_exit_m.
    assert np.max(np.abs(ours["e"][ours["sweeping"]])) <= 0.003 + 1e-9


@pytest.mark.parametrize(
    ("kw", "name"),
    [
        ({"recovery_enter_m": -0.01}, "recovery_enter_m"),
        ({"recovery_enter_m": math.inf}, "recovery_enter_m"),
        ({"recovery_enter_m": 0.01, "recovery_exit_m": 0.01}, "recovery_exit_m"),
        ({"recovery_exit_m": 0.0}, "recovery_exit_m"),
        ({"recovery_approach": 0.0}, "recovery_approach"),
        ({"recovery_approach": 2.0}, "recovery_approach"),
    ],
)
def test_bad_recovery_params_name_the_parameter(kw: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        PathTracker(EAST, TrackingParams(**kw))
