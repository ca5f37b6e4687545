"""Survey rate with detection on (issue 13): the swath bound, the detection-limited speeds and
the mission-time estimate, each checked against arithmetic written out here."""

from __future__ import annotations

import math

import pytest

from robot_server.planning import CoveragePath, SegmentKind
from robot_server.planning.coverage import CoverageParams, plan_coverage
from robot_server.planning.path import Segment
from robot_server.planning.survey import (
    detection_speed_limit,
    detection_yaw_rate_limit,
    max_swath_m,
    mission_time,
    mission_time_s,
    paced_eta_s,
    spin_time_s,
    survey_rate_bound_m2_per_h,
    sweep_speed_limit_mps,
)
from robot_server.scanning import ArmGeometry, SweepParams
from robot_server.tracking import TrackingParams


def test_widest_swath_is_the_arm_sweep_minus_detector_and_tracking_overlap() -> None:
    # Pass half length at the far line (x = 0.78 m): the arm reaches
    # √(0.682² − (0.05 − 0.30 + 0.20 − 0.06)² − (0.78 − 0.44)²) = √(0.465124 − 0.0121 − 0.1156)
    # = 0.58088 m; minus the 0.01 m reach margin: 0.57088 m (< half_width 0.58).
    h = math.sqrt(0.682**2 - 0.11**2 - 0.34**2) - 0.01
    assert h == pytest.approx(0.57088, abs=1e-5)
    # The arm sweeps ±(h + r) = ±0.646 m; the detector needs 2 (r + edge_m) of overlap, the
    # tracking 2 × 0.02 m: 2 (h + r) − 2 (r + 0.03) − 0.04 = 2 (h − 0.05) = 1.0418 m.
    assert max_swath_m() == pytest.approx(2 * (h - 0.03 - 0.02), abs=1e-9)
    assert max_swath_m() == pytest.approx(1.0418, abs=1e-4)
    # A shorter pass (half_width 0.40 m) bounds the swath by 2 (0.40 − 0.05) = 0.70 m.
    assert max_swath_m(SweepParams(half_width_m=0.40)) == pytest.approx(0.70)
    # A longer forearm does not help beyond half_width: 2 (0.58 − 0.05) = 1.06 m.
    assert max_swath_m(arm=ArmGeometry(forearm_m=0.45)) == pytest.approx(1.06)


def test_coverage_params_refuse_a_swath_wider_than_the_arm_sweeps() -> None:
    field = [(0, 0), (6, 0), (6, 5), (0, 5)]
    plan_coverage(field, CoverageParams(swath_m=max_swath_m()))  # the widest is fine
    with pytest.raises(ValueError, match=r"swath_m: 1.1 m is wider than the arm sweeps.*1.042"):
        plan_coverage(field, CoverageParams(swath_m=1.1))
    with pytest.raises(ValueError, match=r"at most 0.700 m"):
        CoverageParams(swath_m=0.75, sweep=SweepParams(half_width_m=0.40)).validate()
    # The thesis's planner (no arm model) takes any swath.
    CoverageParams(swath_m=1.5, feet=False).validate()


def test_detection_limited_speed_arithmetic() -> None:
    # Pass spacing g = 2 × 0.075 × (1 − 0.2) = 0.12 m; pass time T = 2 × 0.58 / 0.5 = 2.32 s:
    # the raster advances g / T = 0.0517 m/s. The gate walks the body on while the completed
    # pass (2 v T behind the new one at the far edge 0.78 m) lies min_lead ahead of the front
    # feet (0.60 + 0.025): v ≤ (0.78 + 0.075 − 0.625 − 0.02) / (2 × 2.32) = 0.04526 m/s.
    sp = SweepParams()
    assert sp.advance_rate_mps() == pytest.approx(0.12 / 2.32)
    v_max = (0.78 + 0.075 - 0.625 - 0.02) / (2 * 2.32)
    assert sweep_speed_limit_mps() == pytest.approx(v_max)
    assert v_max == pytest.approx(0.04526, abs=1e-5)
    assert detection_speed_limit(0.05) == pytest.approx(v_max)  # 91 % of 0.05 m/s
    assert detection_speed_limit(0.03) == pytest.approx(0.03)  # slower than the arm: as asked
    # A faster head (1 m/s: T = 1.16 s) doubles the room: 0.21 / 2.32 = 0.0905 m/s, but the
    # raster then advances 0.12 / 1.16 = 0.1034 m/s: the room decides.
    fast = SweepParams(head_speed_mps=1.0)
    assert sweep_speed_limit_mps(fast) == pytest.approx(0.21 / 2.32)
    # Turning in place the far end of the pass line, hypot(0.78, 0.58) = 0.972 m from the
    # centre, may not outrun the raster: ω ≤ 0.0517 / 0.972 = 0.0532 rad/s.
    assert detection_yaw_rate_limit(0.08) == pytest.approx((0.12 / 2.32) / math.hypot(0.78, 0.58))
    assert detection_yaw_rate_limit(-0.02) == pytest.approx(0.02)
    with pytest.raises(ValueError, match="speed_mps"):
        detection_speed_limit(-0.1)


def test_spin_time_arithmetic() -> None:
    # ε̇ = −0.2 ε saturated at 0.0532 rad/s: saturated while ε > 0.0532 / 0.2 = 0.266 rad.
    # 90°: (1.5708 − 0.266) / 0.0532 = 24.52 s, then 5 ln(0.266 / 0.0873) = 5.57 s → 30.1 s
    # (measured on the kinematic backend with detection: 30–32 s per 90° spin).
    w = (0.12 / 2.32) / math.hypot(0.78, 0.58)
    eps_s = w / 0.2
    five = math.radians(5.0)
    t90 = (math.pi / 2 - eps_s) / w + math.log(eps_s / five) / 0.2
    assert spin_time_s(math.pi / 2, w, 0.2, five) == pytest.approx(t90)
    assert t90 == pytest.approx(30.1, abs=0.1)
    # A 10° turn never saturates: 5 ln(10 / 5) = 3.47 s; below 5° no spin at all.
    assert spin_time_s(math.radians(10), w, 0.2, five) == pytest.approx(5 * math.log(2))
    assert spin_time_s(math.radians(4), w, 0.2, five) == 0.0


def test_mission_time_of_a_two_lane_path_hand_worked() -> None:
    # Lanes of 4 m joined by a 0.75 m connector, the robot facing the first lane:
    #   walk 8.75 m at 0.04526 m/s = 193.3 s;
    #   two 90° spins (lane → connector → lane) on swept ground, at the tracker's 0.08 rad/s:
    #   (π/2 − 0.4) / 0.08 + 5 ln(0.4 / 0.0873) = 14.63 + 7.61 = 22.2 s each;
    #   the arm's first pass before walking and after each spin: 3 × 2.32 s = 6.96 s.
    path = CoveragePath((
        Segment((0.0, 0.0), (4.0, 0.0), SegmentKind.SWEEP),
        Segment((4.0, 0.0), (4.0, 0.75), SegmentKind.TRANSIT),
        Segment((4.0, 0.75), (0.0, 0.75), SegmentKind.SWEEP),
    ))
    v = (0.78 + 0.075 - 0.625 - 0.02) / (2 * 2.32)
    five = math.radians(5)
    t90 = (math.pi / 2 - 0.4) / 0.08 + 5 * math.log(0.4 / five)
    assert spin_time_s(math.pi / 2, 0.08, 0.2, five) == pytest.approx(t90)
    assert t90 == pytest.approx(22.2, abs=0.05)
    mt = mission_time(path, 0.05, yaw=0.0)
    assert mt.walk_s == pytest.approx(8.75 / v)
    assert mt.spins == 2 and mt.spin_s == pytest.approx(2 * t90)
    assert mt.wait_s == pytest.approx(3 * 2.32)
    assert mission_time_s(path, 0.05, yaw=0.0) == pytest.approx(8.75 / v + 2 * t90 + 3 * 2.32)
    # Turns on ground not known to be swept go at the sweep's limit (30.1 s per 90°).
    w = (0.12 / 2.32) / math.hypot(0.78, 0.58)
    gated = mission_time(path, 0.05, yaw=0.0, swept_turns=False)
    assert gated.spin_s == pytest.approx(2 * spin_time_s(math.pi / 2, w, 0.2, five))
    # Detection off: 8.75 / 0.05 = 175 s walking, spins at 0.08 rad/s, no waits.
    off = mission_time(path, 0.05, sweep=None, yaw=0.0)
    assert off.walk_s == pytest.approx(175.0) and off.wait_s == 0.0
    assert off.spin_s == pytest.approx(2 * t90)
    # Time left half-way along the second lane, facing it: 2 m of walking, no spin, no wait.
    left = mission_time(path, 0.05, yaw=math.pi, segment=2, along_m=2.0)
    assert left.total_s == pytest.approx(2.0 / v)
    # Facing north at the connector's end: one 90° spin (and its wait) before the last lane.
    assert mission_time_s(path, 0.05, yaw=math.pi / 2, segment=2) == pytest.approx(
        4.0 / v + t90 + 2.32)
    # Crab connectors: the connector is walked at the commanded speed (15 s) while turning
    # toward the next lane at 0.08 rad/s (1.2 rad); the rest, π − 1.2 rad, is spun there.
    crab = mission_time(path, 0.05, yaw=0.0, tracking=TrackingParams(connector_mode="crab"))
    assert crab.walk_s == pytest.approx(8.0 / v + 0.75 / 0.05)
    assert crab.spins == 1
    assert crab.spin_s == pytest.approx(spin_time_s(math.pi - 1.2, 0.08, 0.2, five))
    # A back-out (the mission's way on: 1 m back along the first lane, heading held, then
    # the lane again) walks backwards: no spin to face the leg, none to face the lane after.
    back = CoveragePath((Segment((2.0, 0.0), (1.0, 0.0), SegmentKind.DETOUR),
                         Segment((1.0, 0.0), (4.0, 0.0), SegmentKind.SWEEP)))
    mt = mission_time(back, 0.05, yaw=0.0, segment=0, along_m=0.0)
    assert mt.spins == 0 and mt.walk_s == pytest.approx(4.0 / v)
    with pytest.raises(ValueError, match="segment"):
        mission_time(path, 0.05, segment=7)
    with pytest.raises(ValueError, match="speed_mps"):
        mission_time(path, 0.0)


def test_survey_rate_bound_is_the_walk_at_speed_and_the_turns_at_the_yaw_rate_limit() -> None:
    # The two-lane path: 8.75 m at 0.05 m/s = 175 s and two 90° turns at 0.08 rad/s =
    # π / 0.08 = 39.27 s, for 6 m² of swath (2 × 4 m × 0.75 m): 6 / 214.27 s = 100.8 m²/h.
    path = CoveragePath((
        Segment((0.0, 0.0), (4.0, 0.0), SegmentKind.SWEEP),
        Segment((4.0, 0.0), (4.0, 0.75), SegmentKind.TRANSIT),
        Segment((4.0, 0.75), (0.0, 0.75), SegmentKind.SWEEP),
    ))
    bound = survey_rate_bound_m2_per_h(path, 6.0, 0.05, 0.08)
    assert bound == pytest.approx(6.0 / (175.0 + math.pi / 0.08) * 3600.0)
    assert bound == pytest.approx(100.8, abs=0.05)
    # No survey of the path is faster than the bound: the mission-time model (detection on
    # or off) always takes longer.
    assert 6.0 / mission_time_s(path, 0.05, yaw=0.0) * 3600.0 < bound
    assert 6.0 / mission_time_s(path, 0.05, sweep=None, yaw=0.0) * 3600.0 < bound
    # A 10 m × 10 m field at the default swath, planned as the bench plans it: 140 m of path
    # and 28 turns (14 lanes) bound it by 107 m²/h, below issue 13's 120 m²/h target.
    field = [(0, 0), (10, 0), (10, 10), (0, 10)]
    big = plan_coverage(field, CoverageParams(swath_m=0.75), start=(0.5, 0.5))
    assert survey_rate_bound_m2_per_h(big, 100.0, 0.05, 0.08) == pytest.approx(106.9, abs=0.5)
    with pytest.raises(ValueError, match="speed_mps"):
        survey_rate_bound_m2_per_h(path, 6.0, 0.0, 0.08)
    with pytest.raises(ValueError, match="area_m2"):
        survey_rate_bound_m2_per_h(path, float("nan"), 0.05, 0.08)


def test_paced_eta_is_the_model_at_the_start_and_the_observed_pace_later() -> None:
    # Nothing walked yet: the model's time left.
    assert paced_eta_s(500.0, 0.0, 0.0) == 500.0
    assert paced_eta_s(500.0, 3.0, 0.5) == 500.0
    # 600 s run for 300 s of the model's time (k = 2), weighted 300 / (300 + 300) = 0.5.
    assert math.isclose(paced_eta_s(300.0, 600.0, 300.0), 300.0 * 1.5)
    # A pace of 10× is clipped to 3 (a robot that stood for its operator a long time
    # mid-lane is not the pace of the rest), and a faster robot lowers the ETA.
    assert math.isclose(paced_eta_s(100.0, 3000.0, 300.0), 100.0 * 2.0)
    assert paced_eta_s(100.0, 240.0, 300.0) < 100.0
    with pytest.raises(ValueError, match="remaining_s"):
        paced_eta_s(-1.0, 10.0, 10.0)


def test_a_mission_walked_at_half_the_modelled_speed_says_so_in_its_eta() -> None:
    """The robot's ETA (``TrackedMission.eta_s``, shown in the station) learns the pace the
    robot keeps: a 30 m lane walked at half the speed the model counts, after 15 m the model
    says 300 s left, the robot takes 600 s; the paced ETA says 450 s, and a re-plan from
    there keeps what the old plan taught it."""
    from protocol import messages as m
    from robot_server.missions import load_mission

    req = m.MissionLoadRequest(mission=m.PathMission(points=[[0.0, 0.0], [30.0, 0.0]]),
                               speed_mps=0.05)
    mis = load_mission(req, (0.0, 0.0))
    assert math.isclose(mis.eta_s(), 600.0, rel_tol=0.01)  # before the first step: the model
    for k in range(6000):  # 600 s at 10 Hz, the body at 0.025 m/s
        mis.step(0.0025 * k, 0.0, 0.0, 0.1)
    assert math.isclose(mis._model_eta_s(), 300.0, rel_tol=0.01)
    assert math.isclose(mis.eta_s(), 450.0, rel_tol=0.02), mis.eta_s()
    before = mis.eta_s()
    rest = CoveragePath((Segment((15.0, 0.0), (30.0, 0.0), SegmentKind.TRANSIT),))
    mis._retrack(rest, 0)
    assert math.isclose(mis.eta_s(), before, rel_tol=0.01), (mis.eta_s(), before)
