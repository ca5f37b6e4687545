"""FreeGait unit behaviour: input checks, commanded stop, failed touchdown (3.6.1, 3.9.3).

The failed-touchdown test scripts the contact sensors instead of a simulator: the gait's
own foot targets are taken as the measured feet (perfect joint servos), the pose follows the
twist the gait applied, and a foot reports contact when it reaches flat ground at z = 0 —
except over a hole, where it never does.
"""

from __future__ import annotations

import numpy as np
import pytest

from robot_server.gait import (
    FreeGait,
    GaitCommand,
    GaitParams,
    LegPhase,
    SensedState,
    StopReason,
    TerrainMap,
)
from robot_server.model import LEG_NAMES, SILO6, TRIPODS
from robot_server.port import BodyPose

ROBOT = SILO6()


def sensed(t: float, feet: np.ndarray, pose: BodyPose | None = None,
           contact: np.ndarray | None = None) -> SensedState:
    return SensedState(t=t, pose=pose or BodyPose(0.0, 0.0, ROBOT.standing_height),
                       feet_body=feet, contact=np.ones(6, bool) if contact is None else contact)


def test_bad_input_is_rejected_with_a_clear_error() -> None:
    gait = FreeGait(ROBOT, GaitParams(), TerrainMap())
    feet = ROBOT.nominal_feet()
    with pytest.raises(ValueError, match="dt"):
        gait.step(GaitCommand(speed=0.05), sensed(0.0, feet), 0.0)
    bad = feet.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="feet_body"):
        gait.step(GaitCommand(speed=0.05), sensed(0.0, bad), 0.1)
    with pytest.raises(ValueError, match="speed"):
        gait.step(GaitCommand(speed=-0.1), sensed(0.0, feet), 0.1)
    with pytest.raises(ValueError, match="me_min"):
        FreeGait(ROBOT, GaitParams(me_min=-1.0), TerrainMap())


def test_zero_command_holds_still_and_says_so() -> None:
    gait = FreeGait(ROBOT, GaitParams(), TerrainMap())
    feet = ROBOT.nominal_feet()
    out = gait.step(GaitCommand(), sensed(0.0, feet), 0.1)
    assert out.stop_reason == StopReason.COMMANDED
    assert out.feet_body == pytest.approx(feet)
    assert all(p == LegPhase.SUPPORT for p in out.phases)
    # Six feet on the nominal stance: the hull's front edge FL–FR at x = 0.42 m is nearer
    # than FL–ML (|0.42·0.50 − 0.38·0| / √(0.42² + 0.12²) = 0.21/0.4368 = 0.481 m).
    assert out.stability_margin == pytest.approx(0.42)


def drive(gait: FreeGait, hole: tuple[float, float, float] | None, duration: float,
          speed: float = 0.025, dt: float = 0.1) -> list:
    """Open-loop drive with scripted contacts (module docstring)."""
    pose = BodyPose(0.0, 0.0, ROBOT.standing_height)
    feet = ROBOT.nominal_feet()
    contact = np.ones(6, bool)
    outs = []
    for n in range(int(round(duration / dt))):
        out = gait.step(GaitCommand(speed=speed), sensed(n * dt, feet, pose, contact), dt)
        outs.append(out)
        v = out.body_velocity
        c, s = np.cos(pose.yaw), np.sin(pose.yaw)
        pose = BodyPose(pose.x + (c * v[0] - s * v[1]) * dt, pose.y + (s * v[0] + c * v[1]) * dt,
                        pose.z, 0.0, 0.0, pose.yaw + v[5] * dt)
        feet = out.feet_body
        world = pose.to_world(feet)
        contact = world[:, 2] <= 1e-9
        if hole is not None:
            contact &= np.hypot(world[:, 0] - hole[0], world[:, 1] - hole[1]) > hole[2]
    return outs


def test_failed_touchdown_declares_a_zone_and_lands_elsewhere() -> None:
    params = GaitParams()
    first = drive(FreeGait(ROBOT, params, TerrainMap()), None, 6.0)
    td = [f for o in first for f in o.touchdowns if f.leg == 0]
    assert td, "FL must land during the first transfer"
    hx, hy, _ = td[0].position

    terrain = TerrainMap()
    outs = drive(FreeGait(ROBOT, params, terrain), (hx, hy, 0.04), 30.0)
    events = [e for o in outs for e in o.events]
    assert any(e.startswith("touchdown failed: FL") for e in events)
    zones = terrain.forbidden_zones
    assert len(zones) == 1
    # Declared where the foot stopped: within the hole, with GaitParams' radii.
    assert np.hypot(zones[0, 0] - hx, zones[0, 1] - hy) < 0.04
    assert tuple(zones[0, 2:]) == (params.failed_zone_radius, params.failed_zone_safety)
    reasons = [o.stop_reason for o in outs]
    k = reasons.index(StopReason.TOUCHDOWN_FAILED)
    # The body is held until the re-planned foot is down, then walks on.
    later = [f for o in outs[k:] for f in o.touchdowns if f.leg == 0]
    assert later
    land = later[0].position
    assert np.hypot(land[0] - zones[0, 0], land[1] - zones[0, 1]) >= zones[0, 3] - 1e-9
    assert StopReason.NONE in reasons[k:]
    for o in outs:
        assert np.isfinite(o.feet_body).all()
        assert o.stability_margin > params.me_min


def _lift_off(dip: tuple[int, float] | None, flicker: int | None = None,
              speed: float = 0.05, dt: float = 0.1) -> tuple[int, int, list, np.ndarray]:
    """(tick of the first lift-off, tripod, events, feet at lift-off) walking on flat ground
    at z = 0 with scripted contacts; ``dip`` (leg, depth [m]): the ground under that leg is
    ``depth`` lower (its foot, put down at z = 0, hovers); ``flicker``: on that tick every
    contact reads nothing (a sensor dropout). The robot stands for the first 5 ticks."""
    gait = FreeGait(ROBOT, GaitParams(), TerrainMap())
    pose = BodyPose(0.0, 0.0, ROBOT.standing_height)
    feet = ROBOT.nominal_feet()
    events: list = []
    for n in range(200):
        world = pose.to_world(feet)
        ground = np.zeros(6)
        if dip is not None:
            ground[dip[0]] = -dip[1]
        contact = world[:, 2] <= ground + 1e-9
        if flicker is not None and n == flicker:
            contact[:] = False
        cmd = GaitCommand(speed=speed if n >= 5 else 0.0)
        out = gait.step(cmd, sensed(n * dt, feet, pose, contact), dt)
        events += list(out.events)
        if any(p != LegPhase.SUPPORT for p in out.phases):
            return n, gait.transfers_started[0][1], events, feet
        v = out.body_velocity  # the body moves as the gait asks (height and levelling too)
        pose = BodyPose(pose.x + v[0] * dt, pose.y + v[1] * dt, pose.z + v[2] * dt,
                        pose.roll + v[3] * dt, pose.pitch + v[4] * dt)
        feet = out.feet_body
    raise AssertionError("no lift-off in 20 s")


def test_the_tripod_that_stays_presses_a_hovering_foot_down_before_the_other_lifts() -> None:
    # On flat ground the first tripod lifts as soon as the body is asked to walk (tick 5);
    # the other one then stands alone.
    n0, tripod, _, _ = _lift_off(None)
    assert n0 == 5

    leg = TRIPODS[1 - tripod][0]
    # Under one of its feet the ground is 5 mm lower: that foot hovers, and lifting the other
    # tripod would leave the robot on two feet. After _HOVER_TICKS = 3 ticks of no contact
    # the foot is pressed 2 mm per tick (3 presses: 6 mm ≥ 5 mm), then the lift goes.
    n, tripod_d, events, feet = _lift_off((leg, 0.005))
    assert tripod_d == tripod
    assert n == n0 + 3
    # (the height control moves the body meanwhile: within 0.5 mm of the 6 mm pressed)
    assert feet[leg, 2] == pytest.approx(ROBOT.nominal_feet()[leg, 2] - 0.006, abs=5e-4)
    assert any(e.startswith(f"support foot {LEG_NAMES[leg]} reads no contact") for e in events)
    # A single tick's dropout of every sensor is a flicker, not a hovering foot: no delay.
    assert _lift_off(None, flicker=n0)[0] == n0
    # A foot over a hole deeper than H_3/2 (0.045 m) is pressed at most that far, then the
    # lift goes anyway (the support set then has two feet: the stability gate decides).
    n_hole, _, _, feet = _lift_off((leg, 0.2))
    # 23 presses (2 mm each, the last reaching 0.046 m); the height control raised the body
    # 3–4 mm meanwhile.
    assert n_hole == n0 + 23
    assert -0.046 <= feet[leg, 2] - ROBOT.nominal_feet()[leg, 2] < -0.04
