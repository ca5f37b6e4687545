"""The chapter-7 control law, one tick at a time (SPEC §4, thesis 7.3, erratum 9)."""

from __future__ import annotations

import math

import pytest

from robot_server.gait.types import GaitMode
from robot_server.planning import CoveragePath, Segment, SegmentKind
from robot_server.tracking import (
    STOP_DONE,
    STOP_LOCALIZATION,
    PathTracker,
    TrackingParams,
    lateral_offset,
    passed_end,
)

P = TrackingParams()  # thesis gains: Kp_φ = 0.2, Kp_α = 0.005 /mm, ε_φmax = 5°, V = 0.05 m/s
DT = 0.1
EAST = [(0.0, 0.0), (10.0, 0.0)]


def test_thesis_gains_are_the_defaults() -> None:
    assert P.kp_heading == 0.2
    assert P.kp_lateral == pytest.approx(0.005 * 1000)  # 0.005 per mm = 5 per m
    assert P.heading_gate == pytest.approx(math.radians(5))
    assert P.crab_max == pytest.approx(math.pi / 2)
    assert P.speed == 0.05


def test_azimuth_feedback_reduces_the_error() -> None:
    # yaw +10° on an east segment: ε = +0.1745 rad ≥ 5° → spin; ω = −0.2 × 0.1745 = −0.0349
    # rad/s (clockwise, toward the segment). The thesis's ω = +Kp ε would turn it further left.
    out = PathTracker(EAST, P).step(0.0, 0.0, math.radians(10), DT)
    assert out.command.mode is GaitMode.SPIN and out.command.speed == 0.0
    assert out.heading_error == pytest.approx(math.radians(10))
    assert out.command.yaw_rate == pytest.approx(-0.2 * math.radians(10))
    # −20° (reference case 1): ω = +0.0698 rad/s.
    out = PathTracker(EAST, P).step(0.0, -0.2, math.radians(-20), DT)
    assert out.command.yaw_rate == pytest.approx(0.2 * math.radians(20))


def test_yaw_rate_is_limited() -> None:
    # 90° off: −0.2 × π/2 = −0.314 rad/s, limited to max_yaw_rate = 0.08 rad/s.
    out = PathTracker(EAST, P).step(0.0, 0.0, math.pi / 2, DT)
    assert out.command.yaw_rate == pytest.approx(-0.08)


@pytest.mark.parametrize(
    ("seg", "pos", "e_expected"),
    [
        # East segment, CoG 10 mm to the left (north): e = +0.01 m.
        (((0, 0), (10, 0)), (1.0, 0.01), 0.01),
        # North segment, CoG 20 mm east = to its right: e = −0.02 m.
        (((0, 0), (0, 10)), (0.02, 1.0), -0.02),
        # West segment, CoG 30 mm south = to its left: e = +0.03 m.
        (((10, 0), (0, 0)), (5.0, -0.03), 0.03),
    ],
)
def test_crab_moves_the_cog_toward_the_segment(seg: tuple, pos: tuple, e_expected: float) -> None:
    path = CoveragePath.from_points(seg)
    s = path.segments[0]
    yaw = s.heading
    out = PathTracker(path, P).step(pos[0], pos[1], yaw, DT)
    assert out.lateral_error == pytest.approx(e_expected)
    assert out.command.mode is GaitMode.CRAB and out.command.speed == P.speed
    # α = −Kp_α e: 10 mm → −0.05 rad (clockwise = to the right, back onto the line);
    # −20 mm → +0.1 rad; 30 mm → −0.15 rad. σ = +sign(q) of (7.6) would give the opposite.
    assert out.command.crab_angle == pytest.approx(-5.0 * e_expected)
    # One tick of body motion along yaw + α brings the CoG closer: de = V sin(α) dt.
    a = yaw + out.command.crab_angle
    nxt = (pos[0] + P.speed * DT * math.cos(a), pos[1] + P.speed * DT * math.sin(a))
    assert abs(lateral_offset(nxt, s)) < abs(e_expected)


def test_crab_saturates_at_alpha_max() -> None:
    # 0.5 m to the right: Kp_α e = 2.5 rad > π/2 → α = +π/2 (pure sideways walk to the left).
    out = PathTracker(EAST, P).step(1.0, -0.5, 0.0, DT)
    assert out.command.crab_angle == pytest.approx(math.pi / 2)


def test_heading_error_is_compensated_so_the_crab_closes_the_gap() -> None:
    # yaw +3° (< 5°: crab), CoG 1 mm left. Thesis law: α = −0.005 rad, direction relative to
    # the segment ε + α = +0.0474 rad → the CoG drifts left, away (erratum 9). Corrected:
    # α = −0.005 − 0.0524 = −0.0574 rad, direction −0.005 rad → toward.
    eps = math.radians(3)
    fixed = PathTracker(EAST, P).step(1.0, 0.001, eps, DT)
    assert fixed.command.crab_angle == pytest.approx(-0.005 - eps)
    assert math.sin(eps + fixed.command.crab_angle) < 0
    thesis = PathTracker(EAST, TrackingParams(compensate_heading=False)).step(1.0, 0.001, eps, DT)
    assert thesis.command.crab_angle == pytest.approx(-0.005)
    assert math.sin(eps + thesis.command.crab_angle) > 0


def test_segment_switch_past_the_perpendicular() -> None:
    seg = Segment((0.0, 0.0), (1.0, 0.0))
    # u · (CoG − P¹) with u = (1, 0): −0.5 at x = 0.5 (no switch), 0 at x = 1.0 (switch), even
    # 0.3 m off the line.
    assert not passed_end((0.5, 0.3), seg)
    assert not passed_end((0.999, 0.3), seg)
    assert passed_end((1.0, 0.3), seg)
    # The thesis's w = P¹ − CoG gives u · w = +0.5 ≥ 0 at x = 0.5: it would switch halfway.
    assert 1.0 * (1.0 - 0.5) >= 0
    tr = PathTracker([(0, 0), (1, 0), (1, 1)], P)
    assert tr.step(0.999, 0.0, 0.0, DT).segment == 0
    out = tr.step(1.0, 0.0, 0.0, DT)
    assert out.segment == 1
    # New segment heading 90°, yaw 0: ε = −90° → spin (counter-clockwise, limited 0.08 rad/s).
    assert out.command.mode is GaitMode.SPIN
    assert out.command.yaw_rate == pytest.approx(0.08)
    assert out.heading_error == pytest.approx(-math.pi / 2)


def test_spin_until_aligned_then_crab_and_speed_gate() -> None:
    tr = PathTracker(EAST, P)
    assert tr.step(0.0, 0.0, math.radians(6), DT).command.mode is GaitMode.SPIN
    out = tr.step(0.0, 0.0, math.radians(4.9), DT)  # below ε_spin = 5°: crab at V_CHN (7.7)
    assert out.command.mode is GaitMode.CRAB and out.command.speed == P.speed
    assert out.sweeping
    # A kick past 5° stops the body (7.7) and the spin turns it back.
    out = tr.step(0.5, 0.0, math.radians(5.5), DT)
    assert out.command.speed == 0.0 and out.command.mode is GaitMode.SPIN
    assert not out.sweeping


def test_spinning_does_not_overshoot_within_a_tick() -> None:
    # ε = 0.001 rad: −Kp ε = −0.0002 rad/s, and a 10 s tick would turn 0.002 > ε: the rate is
    # cut to −ε / dt = −0.0001 rad/s.
    out = PathTracker(EAST, P).step(0.0, 0.0, 0.001, 10.0)
    assert out.command.yaw_rate == pytest.approx(-0.0001)


def test_localization_budget_stops_and_resumes() -> None:
    tr = PathTracker([(0, 0), (1, 0), (1, 1)], P)
    stopped = tr.step(1.2, 0.0, 0.0, DT, budget_exceeded=True)
    assert stopped.command.speed == 0.0 and stopped.command.yaw_rate == 0.0
    assert stopped.stop_reason == STOP_LOCALIZATION
    assert stopped.segment == 0  # no switch on an untrusted estimate
    resumed = tr.step(0.5, 0.0, 0.0, DT)
    assert resumed.stop_reason is None and resumed.command.speed == P.speed


def test_done_after_the_last_end() -> None:
    tr = PathTracker([(0, 0), (1, 0)], P)
    out = tr.step(1.01, 0.0, 0.0, DT)
    assert out.done and out.segment == 1 and out.command.speed == 0.0
    assert out.stop_reason == STOP_DONE


def test_crab_connector_keeps_walking_while_turning() -> None:
    path = CoveragePath((
        Segment((0, 0), (2, 0), SegmentKind.SWEEP),
        Segment((2, 0), (2, 0.75), SegmentKind.TRANSIT),
        Segment((2, 0.75), (0, 0.75), SegmentKind.SWEEP),
    ))
    tr = PathTracker(path, TrackingParams(connector_mode="crab"))
    out = tr.step(2.0, 0.0, 0.0, DT)
    # On the connector (heading 90°) with yaw 0: walk at α = +90° (sideways, left) at V_CHN and
    # turn toward the next swath's heading (180°): ε = −π → ω = +0.08 rad/s (limited).
    assert out.segment == 1 and out.command.mode is GaitMode.CRAB
    assert out.command.crab_angle == pytest.approx(math.pi / 2)
    assert out.command.speed == 0.05
    assert out.command.yaw_rate == pytest.approx(0.08)
    spin = PathTracker(path, TrackingParams()).step(2.0, 0.0, 0.0, DT)
    assert spin.command.mode is GaitMode.SPIN and spin.command.speed == 0.0



def test_a_back_out_turns_back_in_place_to_the_heading_it_walked_in_with() -> None:
    # Stuck 34° into a spin beside a zone (the L 8 m × 6 m survey, seed 1, MuJoCo): the
    # re-plan backs out west along the lane it walked east on. With the heading it walked in
    # with held, it turns back in place first (its feet retrace the footholds they had),
    # then walks backwards (α = 180°) without turning.
    path = CoveragePath((
        Segment((3.6, 4.6), (2.8, 4.6), SegmentKind.DETOUR),
        Segment((2.8, 4.6), (2.8, 5.4), SegmentKind.TRANSIT),
    ))
    tr = PathTracker(path, P, hold_heading=0.0)
    out = tr.step(3.6, 4.6, 0.6, DT)
    assert out.command.mode is GaitMode.SPIN and out.command.speed == 0.0
    assert out.command.yaw_rate == pytest.approx(-0.08)  # back towards 0, at the limit
    out = tr.step(3.6, 4.6, 0.01, DT)
    assert out.command.mode is GaitMode.CRAB and out.command.speed == P.speed
    assert abs(out.command.crab_angle) == pytest.approx(math.pi - 0.01, abs=1e-3)
    # Once it walks, a heading error does not stop it to spin again (a detour never spins).
    assert tr.step(3.5, 4.6, 0.1, DT).command.mode is GaitMode.CRAB
    # Without a held heading the back-out keeps the heading the body has.
    out = PathTracker(path, P).step(3.6, 4.6, 0.6, DT)
    assert out.command.mode is GaitMode.CRAB and out.command.yaw_rate == pytest.approx(0.0)

@pytest.mark.parametrize(
    ("field", "value", "name"),
    [
        ("kp_heading", 0.0, "kp_heading"),
        ("kp_lateral", -5.0, "kp_lateral"),
        ("speed", math.nan, "speed"),
        ("crab_max", 2.0, "crab_max"),
        ("spin_exit", math.radians(10), "spin_exit"),
        ("connector_mode", "teleport", "connector_mode"),
    ],
)
def test_bad_params_name_the_parameter(field: str, value: object, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        PathTracker(EAST, TrackingParams(**{field: value}))


def test_bad_path_and_inputs() -> None:
    with pytest.raises(ValueError, match="at least 2 points"):
        PathTracker([(0.0, 0.0)], P)
    with pytest.raises(ValueError, match="zero length"):
        PathTracker([(1.0, 1.0), (1.0, 1.0)], P)
    tr = PathTracker(EAST, P)
    with pytest.raises(ValueError, match="dt"):
        tr.step(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        tr.step(math.nan, 0.0, 0.0, DT)
