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
from robot_server.model import SILO6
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
