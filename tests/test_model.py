"""SILO6 model: dimensions from SPEC §1, kinematics round trips, work volumes reachable."""

import numpy as np
import pytest

from robot_server.model import LEG_NAMES, SILO6, TRIPODS, candidate_footholds
from robot_server.port import BodyPose, rotation_zyx


@pytest.fixture(scope="module")
def robot() -> SILO6:
    return SILO6()


def test_dimensions_match_spec(robot: SILO6) -> None:
    assert (robot.coxa_length, robot.femur_length, robot.tibia_length) == (0.094, 0.250, 0.250)
    assert robot.body_mass == pytest.approx(44.34)
    # 44.34 + 6 × (1.0 + 0.5 + 0.6) = 56.94 kg
    assert robot.total_mass == pytest.approx(56.94)
    hips = robot.hips
    # Middle legs mounted 0.125 m further out than front/rear (SPEC §1).
    assert hips[2, 1] - hips[0, 1] == pytest.approx(0.125)
    assert hips[3, 1] - hips[1, 1] == pytest.approx(-0.125)
    # Odd legs left (y > 0), even legs right.
    assert all(hips[i, 1] > 0 for i in (0, 2, 4))
    assert all(hips[i, 1] < 0 for i in (1, 3, 5))


def test_tripods_are_the_thesis_ones() -> None:
    # Tripod 1 = legs {1, 4, 5}, tripod 2 = {2, 3, 6} (SPEC §1), front/centre/rear.
    assert [LEG_NAMES[i] for i in TRIPODS[0]] == ["FL", "MR", "RL"]
    assert [LEG_NAMES[i] for i in TRIPODS[1]] == ["FR", "ML", "RR"]


def test_fk_ik_round_trip_over_the_work_volumes(robot: SILO6) -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        feet = np.array(
            [
                [
                    rng.uniform(*wv.x_range),
                    rng.uniform(*wv.y_range),
                    rng.uniform(wv.z_min, wv.z_max),
                ]
                for wv in robot.work_volumes
            ]
        )
        q, ok = robot.inverse_kinematics(feet)
        assert ok.all()
        np.testing.assert_allclose(robot.forward_kinematics(q), feet, atol=1e-12)


def test_ik_flags_unreachable_targets(robot: SILO6) -> None:
    feet = robot.nominal_feet()
    feet[0] = [2.0, 2.0, -0.3]  # 2.8 m away from a 0.594 m leg
    q, ok = robot.inverse_kinematics(feet)
    assert not ok[0] and ok[1:].all()
    assert np.isfinite(q).all()


def test_every_work_volume_is_reachable(robot: SILO6) -> None:
    assert robot.check_work_volumes(samples=7) == []


def test_knee_is_above_the_foot(robot: SILO6) -> None:
    # Insect configuration: tibia joint angle negative, knee higher than the foot.
    q, _ = robot.inverse_kinematics(robot.nominal_feet())
    assert (q[:, 2] < 0).all()


@pytest.mark.parametrize("crab_deg", [0.0, 180.0, 20.0, 90.0, -135.0])
def test_candidates_inside_work_volume_and_ahead(robot: SILO6, crab_deg: float) -> None:
    a = np.radians(crab_deg)
    d = np.array([np.cos(a), np.sin(a)])
    for leg, wv in enumerate(robot.work_volumes):
        pts = candidate_footholds(robot, leg, a, n=15)
        assert pts.shape == (15, 2)
        assert wv.contains_xy(pts).all()
        # Mostly ahead of the box centre along the motion: they leave kinematic travel.
        ahead = (pts - np.asarray(wv.center_xy)) @ d
        assert np.mean(ahead) > 0


def test_travel_to_wall(robot: SILO6) -> None:
    wv = robot.work_volumes[0]
    c = np.array(wv.center_xy)
    # From the centre, moving backwards (−x) the wall is half_x = 0.18 m away.
    assert wv.travel_to_wall(c, np.array([-1.0, 0.0])) == pytest.approx(0.18)
    # Diagonal at 45°: limited by the across-track wall, 0.06 / sin 45°.
    d = np.array([1.0, 1.0]) / np.sqrt(2)
    assert wv.travel_to_wall(c, d) == pytest.approx(0.06 * np.sqrt(2))


def test_body_pose_round_trip() -> None:
    pose = BodyPose(1.0, -2.0, 0.3, roll=0.05, pitch=-0.02, yaw=1.2)
    p = np.array([[0.1, 0.2, -0.3], [0.4, -0.5, 0.6]])
    np.testing.assert_allclose(pose.to_body(pose.to_world(p)), p, atol=1e-12)
    r = rotation_zyx(0.1, 0.2, 0.3)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
