"""The per-tick pipeline (robot_server.controller) on the kinematic backend: truth estimates,
the sensed state handed to the gait, IK of the gait's targets."""

import numpy as np
import pytest

from robot_server.controller import Controller, truth_estimate
from robot_server.gait import FreeGait, GaitParams
from robot_server.gait.types import GaitCommand
from robot_server.localization import LocalizationConfig, make_localizer
from robot_server.model import SILO6
from robot_server.port import BodyPose
from sim.kinematic_backend import KinematicBackend
from sim.world import TerrainSpec, World, terrain_map_from

ROBOT = SILO6()


def setup(terrain: TerrainSpec, localizer_kind: str | None):
    world = World.build(terrain)
    start = BodyPose(1.0, -0.5, yaw=0.3)
    kb = KinematicBackend(world, ROBOT, start)
    tmap = terrain_map_from(world)
    frame = kb.read()
    gait = FreeGait(ROBOT, GaitParams(), tmap,
                    initial_feet_body=ROBOT.forward_kinematics(frame.joint_angles))
    loc = None
    if localizer_kind:
        cfg = LocalizationConfig().with_start(start.x, start.y, start.yaw)
        loc = make_localizer(localizer_kind, ROBOT, cfg)
    return kb, Controller(ROBOT, gait, loc, terrain_height=tmap.height), frame


def test_truth_estimate_is_the_true_pose_with_zero_covariance() -> None:
    kb, ctrl, frame = setup(TerrainSpec("flat"), None)
    est = ctrl.estimate(frame)
    assert (est.x, est.y, est.yaw) == (frame.truth.x, frame.truth.y, frame.truth.yaw)
    assert np.array_equal(est.P, np.zeros((3, 3)))
    assert truth_estimate(frame).x == est.x
    assert est.support_feet == 6


def test_sensed_height_from_the_terrain_map_under_the_feet() -> None:
    # On a 6° slope with a perfect map and exact encoders the body height the controller
    # derives from the supporting feet equals the true height (the body sits on its feet).
    kb, ctrl, frame = setup(TerrainSpec("slope", slope_deg=6, direction_deg=45), "odometry")
    est = ctrl.estimate(frame)
    sensed = ctrl.sensed_state(frame, est)
    assert sensed.pose.z == pytest.approx(frame.truth.z, abs=1e-9)
    assert (sensed.pose.x, sensed.pose.y, sensed.pose.yaw) == pytest.approx(
        (frame.truth.x, frame.truth.y, frame.truth.yaw), abs=1e-9)
    np.testing.assert_allclose(sensed.feet_body, kb.feet_body(), atol=1e-12)


def test_act_turns_gait_targets_into_joint_targets() -> None:
    kb, ctrl, frame = setup(TerrainSpec("flat"), None)
    cmd = GaitCommand(0.0, 0.05, 0.0)
    for _ in range(30):
        est = ctrl.estimate(frame)
        tick = ctrl.act(frame, est, cmd, 0.1)
        q, ok = ROBOT.inverse_kinematics(tick.gait.feet_body)
        np.testing.assert_array_equal(tick.joint_targets, q)
        np.testing.assert_array_equal(tick.reachable, ok)
        assert tick.command == cmd and tick.t == frame.t
        kb.command(tick.joint_targets)
        kb.step(0.1)
        frame = kb.read()
    # The body walked forward along its 0.3 rad heading.
    p = frame.truth
    assert np.hypot(p.x - 1.0, p.y + 0.5) > 0.02
    assert np.arctan2(p.y + 0.5, p.x - 1.0) == pytest.approx(0.3, abs=0.02)
