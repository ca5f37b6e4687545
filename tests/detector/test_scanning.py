"""Scanning arm kinematics, the sweep raster, the swept-ground rule and σ propagation."""

import numpy as np
import pytest

from robot_server.gait.terrain import TerrainMap
from robot_server.gait.types import GaitCommand, GaitMode
from robot_server.model import SILO6
from robot_server.port import BodyPose
from robot_server.scanning import (
    ArmGeometry,
    ArmSweep,
    ScanningUnit,
    SweepParams,
    footprint_extent,
    head_world_covariance,
    start_footprint,
    sweep_lead,
    walks_on_swept_ground,
)

ARM = ArmGeometry()
ROBOT = SILO6()
SP = SweepParams()


def test_arm_dimensions_are_the_thesis_ones() -> None:
    # Table B.1: links 60, 341, 341, 200 mm; reach 0.682 m (SPEC §1).
    assert (ARM.base_link_m, ARM.upper_arm_m, ARM.forearm_m, ARM.wrist_link_m) == (
        0.060, 0.341, 0.341, 0.200)
    assert ARM.reach == pytest.approx(0.682)
    # Mounted at the body front (0.88 m long body).
    assert ARM.base_body[0] == pytest.approx(ROBOT.body_length / 2)


def test_arm_ik_fk_round_trip_and_level_head() -> None:
    rng = np.random.default_rng(0)
    targets = np.column_stack([rng.uniform(0.6, 0.9, 50), rng.uniform(-0.4, 0.4, 50),
                               np.full(50, -0.25)])
    q, ok = ARM.inverse_kinematics(targets)
    assert ok.all()
    assert np.allclose(ARM.forward_kinematics(q), targets, atol=1e-9)
    # The wrist link hangs vertically: absolute pitch q2 + q3 + q4 = −π/2 (head level).
    assert np.allclose(q[:, 1] + q[:, 2] + q[:, 3], -np.pi / 2)
    # Elbow up: the elbow is above the shoulder–wrist line.
    assert np.all(q[:, 2] < 0)


def test_arm_reach_limit() -> None:
    # Shoulder at z = 0.06, wrist 0.2 above the head: a head at z = −0.25 has the wrist
    # 0.11 below the shoulder, so its horizontal reach is √(0.682² − 0.11²) = 0.6731 m.
    r = np.sqrt(0.682**2 - 0.11**2)
    bx = ARM.base_body[0]
    _, ok = ARM.inverse_kinematics(np.array([[bx + r - 1e-4, 0, -0.25], [bx + r + 1e-3, 0,
                                                                            -0.25]]))
    assert ok.tolist() == [True, False]
    assert ARM.lateral_reach(bx, -0.25) == pytest.approx(r)
    # Never under the body.
    _, ok = ARM.inverse_kinematics(np.array([[bx + 0.05, 0.3, -0.25]]))
    assert not ok[0]


def test_sweep_params_are_reachable_and_cover_the_feet() -> None:
    SP.validate(ARM)
    _, _, y_max = footprint_extent(ROBOT)
    # Middle feet land up to |y| = 0.50 + 0.06 + 0.025 = 0.585 m: the strip must cover them.
    assert y_max == pytest.approx(0.585)
    assert SP.half_width_m + SP.footprint_radius_m > y_max
    with pytest.raises(ValueError, match="half_width_m"):
        SweepParams(half_width_m=0.68).validate(ARM)


def _walk(v: float, seconds: float, sweep: ArmSweep, yaw: float = 0.0):
    dt = 0.1
    out = []
    for k in range(int(seconds / dt)):
        t = k * dt
        pose = BodyPose(v * t * np.cos(yaw), v * t * np.sin(yaw), yaw=yaw)
        out.append((pose, sweep.step(t, dt, pose)))
    return out


def test_passes_are_parallel_world_lines_one_spacing_apart() -> None:
    sweep = ArmSweep()
    ticks = _walk(0.05, 30.0, sweep)
    world = np.vstack([tk.head_world for _, tk in ticks])
    pid = np.concatenate([tk.pass_id for _, tk in ticks])
    body = np.vstack([tk.head_body for _, tk in ticks])
    _, ok = ARM.inverse_kinematics(body)
    assert ok.all()
    xs = [world[pid == p, 0] for p in np.unique(pid)[1:-1]]
    # Within a pass the head stays on one world line x = const (walking along +x).
    assert max(float(np.ptp(x)) for x in xs) < 1e-9
    gaps = np.diff([x[0] for x in xs])
    # Spacing 2 r (1 − overlap) = 2 · 0.075 · 0.8 = 0.12 m, never more.
    assert np.all(gaps <= SP.pass_spacing_m + 1e-9)
    assert np.all(gaps > 0)


def test_a_standing_robot_builds_a_lead() -> None:
    sweep = ArmSweep()
    ticks = _walk(0.0, 10.0, sweep)
    pose = ticks[-1][0]
    # Lines advance to the front of the reachable band (0.60, 0.72, then 0.78, where the
    # 0.58 m half pass is still within the 0.682 m reach): lead = 0.78 + 0.075 − (0.42 + 0.18
    # + 0.025) = 0.23 m (front work volume centre 0.42, half stroke 0.18, foot radius 0.025).
    assert sweep.lead_m(pose, ROBOT) == pytest.approx(0.78 + 0.075 - 0.625)


def test_feet_only_land_on_swept_ground_when_walking_ahead() -> None:
    # Straight walk at the nominal 0.05 m/s with the real TerrainMap: every point a foot can
    # reach (work volumes grown by the foot radius) is swept at every instant, start included.
    terrain = TerrainMap(require_swept=True)
    unit = ScanningUnit(terrain=terrain)
    unit.mark_start(BodyPose(0.0, 0.0), ROBOT)
    rng = np.random.default_rng(0)
    xf, xr, ym = footprint_extent(ROBOT)
    checked = 0
    x, waited = 0.0, 0
    for k in range(600):
        t = 0.1 * k
        pose = BodyPose(x, 0.0)
        tick = unit.sweep(t, 0.1, pose)
        unit.process(tick, np.zeros(len(tick.t)), np.zeros((3, 3)))
        # The controller's speed gate: the robot waits until the first pass is complete.
        gate = sweep_lead(GaitCommand(speed=0.05), unit.arm_sweep.lead_m(pose, ROBOT), SP,
                          ROBOT)
        x += 0.1 * 0.05 * gate.speed_factor if gate.ok else 0.0
        waited += not gate.ok
        pts = np.column_stack([rng.uniform(xr, xf, 200), rng.uniform(-ym, ym, 200)])
        inside_wv = np.zeros(200, bool)
        for wv in ROBOT.work_volumes:
            (x0, x1), (y0, y1) = wv.x_range, wv.y_range
            r = ROBOT.foot_radius
            inside_wv |= ((pts[:, 0] >= x0 - r) & (pts[:, 0] <= x1 + r)
                          & (pts[:, 1] >= y0 - r) & (pts[:, 1] <= y1 + r))
        world = pose.to_world(np.column_stack([pts, np.zeros(200)]))[:, :2]
        assert terrain.swept(world[inside_wv]).all(), f"unswept foothold at t = {t:.1f} s"
        checked += int(inside_wv.sum())
    assert checked > 10_000
    # It waited for the first pass (2.3 s), then walked at full speed or stood (the gate scales
    # nothing at 0.05 m/s < g/T = 0.0517 m/s). With the 0.36 m stroke the front feet reach
    # 0.625 m, so the lead of the last completed pass runs out inside the 0.60–0.78 m band
    # once per few passes: the robot stands ≈ 12 % of the time (75 of 600 ticks, seed-free).
    assert 23 <= waited <= 0.15 * 600
    assert x == pytest.approx(0.05 * (60.0 - 0.1 * waited), abs=0.01)
    # Ground beside the strip is not swept, so the gait may not step there.
    assert not terrain.swept(np.array([[1.0, 0.80]]))[0]


@pytest.mark.parametrize(
    ("command", "lead", "ok", "factor", "reason"),
    [
        # Nominal 0.05 m/s: sweep rate g/T = 0.12 / (2·0.58/0.5) = 0.0517 m/s suffices.
        (GaitCommand(speed=0.05), 0.1, True, 1.0, ""),
        # 0.10 m/s: factor 0.0517 / 0.10.
        (GaitCommand(speed=0.10), 0.1, True, 0.12 / 2.32 / 0.10, "sweep rate"),
        (GaitCommand(speed=0.05, crab_angle=np.pi), 0.1, False, 0.0, "walks away"),
        (GaitCommand(speed=0.05, crab_angle=np.radians(30)), 0.1, False, 0.0, "drifts"),
        (GaitCommand(speed=0.05), -0.01, False, 0.0, "waiting for the arm"),
        # Spinning at 0.2 rad/s: the line end (0.78, 0.58) at ρ = 0.972 m moves 0.194 m/s.
        (GaitCommand(yaw_rate=0.2, mode=GaitMode.SPIN), 0.1, True,
         0.12 / 2.32 / (0.2 * np.hypot(0.78, 0.58)), "sweep rate"),
        (GaitCommand(), -1.0, True, 1.0, ""),
    ],
)
def test_sweep_lead(command: GaitCommand, lead: float, ok: bool, factor: float,
                    reason: str) -> None:
    r = sweep_lead(command, lead, SP, ROBOT)
    assert r.ok is ok
    assert r.speed_factor == pytest.approx(factor)
    assert reason in r.reason


def test_sigma_propagation_hand_worked() -> None:
    cov = np.diag([1e-4, 1e-4, 1e-4])
    # yaw 0, head 1 m ahead: J = [[1, 0, 0], [0, 1, 1]] → diag(1e-4, 1e-4 + 1e-4).
    assert np.allclose(head_world_covariance(cov, 0.0, np.array([1.0, 0.0])),
                       np.diag([1e-4, 2e-4]))
    # yaw 90°: the head is 1 m north; a yaw error moves it east: diag(2e-4, 1e-4).
    assert np.allclose(head_world_covariance(cov, np.pi / 2, np.array([1.0, 0.0])),
                       np.diag([2e-4, 1e-4]))
    # Correlated x–yaw covariance: Σ = [[a, 0, c], [0, b, 0], [c, 0, d]], head (0, 0.5),
    # yaw 0 → J = [[1, 0, −0.5], [0, 1, 0]]: xx = a − 2·0.5·c + 0.25 d.
    a, b, c, d = 4e-4, 1e-4, 1e-4, 4e-4
    full = np.array([[a, 0, c], [0, b, 0], [c, 0, d]])
    out = head_world_covariance(full, 0.0, np.array([0.0, 0.5]), arm_sigma_m=0.002)
    assert out[0, 0] == pytest.approx(a - c + 0.25 * d + 4e-6)
    assert out[1, 1] == pytest.approx(b + 4e-6)


def test_start_footprint_holds_every_reachable_foothold() -> None:
    pose = BodyPose(2.0, 1.0, yaw=0.3)
    poly = start_footprint(pose, ROBOT)
    from matplotlib.path import Path
    feet = pose.to_world(ROBOT.nominal_feet())[:, :2]
    assert Path(poly).contains_points(feet).all()


def test_a_robot_backing_out_turned_off_its_track_may_go_without_the_arm() -> None:
    # The 10 m survey, seed 0: backing out 21° off the strip it had swept, the outer feet
    # reach beyond the strip; asking for all their reach held the robot for good. Each
    # leg keeping at least half its work volume on swept ground is enough (the foothold
    # search keeps the feet there); a strip too narrow for that still holds it.
    pose = BodyPose(5.05, 2.39, 0.0, 0.0, 0.0, np.radians(21.0))
    back = GaitCommand(crab_angle=np.pi, speed=0.05, yaw_rate=0.0)

    def strip(y0: float, y1: float):
        return lambda xy: (np.asarray(xy)[..., 1] >= y0) & (np.asarray(xy)[..., 1] <= y1)

    assert walks_on_swept_ground(back, pose, ROBOT, strip(1.74, 2.94))
    assert not walks_on_swept_ground(back, pose, ROBOT, strip(1.74, 2.94), min_swept=1.0)
    assert not walks_on_swept_ground(back, pose, ROBOT, strip(2.2, 2.6))
    # Turning in place needs the spin disc swept: 99 % of its 960 probes (20 radii 0.03 m
    # apart × 48 angles). A strip ending 0.45 m beside the centre (y = 2.84) leaves 32 probes
    # of the 0.57 m disc out (3.3 %): held; one ending at 0.55 m, 5 probes (0.5 %): it turns.
    spin = GaitCommand(crab_angle=0.0, speed=0.0, yaw_rate=0.08, mode=GaitMode.SPIN)
    assert not walks_on_swept_ground(spin, pose, ROBOT, strip(1.5, 2.84), spin_radius_m=0.57)
    assert walks_on_swept_ground(spin, pose, ROBOT, strip(1.5, 2.94), spin_radius_m=0.57)
    assert walks_on_swept_ground(spin, pose, ROBOT, strip(1.5, 3.0), spin_radius_m=0.57)
    # One raster cell unswept at the disc's rim (the 10 m survey's lane-start spins, held at
    # 0.053 rad/s for it) does not hold the turn; a sector of the rim (≥ 10 probes) does.
    rim = np.array([pose.x + 0.57, pose.y])

    def all_but(centre: np.ndarray, r: float):
        return lambda xy: np.hypot(*(np.asarray(xy)[..., :2] - centre).T) > r

    assert walks_on_swept_ground(spin, pose, ROBOT, all_but(rim, 0.005), spin_radius_m=0.57)
    assert not walks_on_swept_ground(spin, pose, ROBOT, all_but(rim, 0.2), spin_radius_m=0.57)


def test_a_robot_whose_front_reach_is_unswept_may_back_out_over_its_track() -> None:
    # The 8 m × 6 m L, kinematic, seed 5: stopped at (5.41, 2.18) heading north with its
    # front legs' reach two-thirds unswept, every back-out along its own track was held by
    # the gate ("walks away from the swept ground ahead") though each step back gained swept
    # ground; six ways on at one spot, then the mission ended. Backing out now goes; walking
    # on into the unswept ground, or sideways along its edge, still waits for the arm.
    pose = BodyPose(5.41, 2.18, 0.0, 0.0, 0.0, np.radians(91.0))

    def swept(xy):
        return np.asarray(xy)[..., 1] <= pose.y + 0.25  # behind it, and a little ahead

    back = GaitCommand(crab_angle=np.pi, speed=0.05, yaw_rate=0.0)
    on = GaitCommand(crab_angle=0.0, speed=0.05, yaw_rate=0.0)
    side = GaitCommand(crab_angle=-np.pi / 2, speed=0.05, yaw_rate=0.0)  # east
    assert walks_on_swept_ground(back, pose, ROBOT, swept)
    assert not walks_on_swept_ground(on, pose, ROBOT, swept)
    assert not walks_on_swept_ground(side, pose, ROBOT, lambda xy: swept(xy) & (
        np.asarray(xy)[..., 0] <= pose.x + 0.5))  # its east legs would lose swept ground
