"""The station's pure parts: scene geometry, hold-to-drive streaming, gait diagram, planning
preview split. No browser here (see test_browser_*.py for the page itself)."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from operator_ui.fleet import gait_diagram
from operator_ui.panels.fields import ground_hit
from operator_ui.panels.mission import format_duration, split_by_kind
from operator_ui.scene import (
    ZONE_COLOURS,
    SweptGrid,
    leg_joint_points,
    leg_segments_world,
    terrain_mesh,
    uncertainty_ellipse,
    yaw_wxyz,
    zone_segments,
)
from operator_ui.teleop import TeleopParams, TeleopSetpoint, TeleopStreamer, clamp_setpoint
from robot_server.model import SILO6
from robot_server.planning import CoverageParams, SegmentKind, plan_coverage
from robot_server.port import BodyPose, rotation_zyx


def test_leg_chain_ends_at_forward_kinematics_foot() -> None:
    robot = SILO6()
    rng = np.random.default_rng(7)
    q, _ = robot.inverse_kinematics(robot.nominal_feet())
    q = q + rng.uniform(-0.2, 0.2, size=q.shape)
    chain = leg_joint_points(robot, q)
    np.testing.assert_allclose(chain[:, -1], robot.forward_kinematics(q), atol=1e-12)
    np.testing.assert_allclose(chain[:, 0], robot.hips)
    # Link lengths of the drawn chain are SILO6's (SPEC §1: 0.094, 0.250, 0.250 m); the
    # last link also carries the foot radius drop (0.025 m) below the ankle.
    np.testing.assert_allclose(np.linalg.norm(chain[:, 1] - chain[:, 0], axis=1), 0.094)
    np.testing.assert_allclose(np.linalg.norm(chain[:, 2] - chain[:, 1], axis=1), 0.250)


def test_leg_segments_follow_the_body_pose() -> None:
    robot = SILO6()
    q, _ = robot.inverse_kinematics(robot.nominal_feet())
    pose = BodyPose(2.0, 1.0, 0.3, 0.05, -0.02, 0.7)
    segs = leg_segments_world(robot, pose, q)
    assert segs.shape == (18, 2, 3)
    feet_world = pose.to_world(robot.forward_kinematics(q))
    np.testing.assert_allclose(segs[2::3, 1], feet_world, atol=1e-12)


def test_quaternion_matches_zyx_rotation() -> None:
    for roll, pitch, yaw in [(0.0, 0.0, 1.2), (0.1, -0.2, -2.5), (0.3, 0.4, 3.0)]:
        w, x, y, z = yaw_wxyz(roll, pitch, yaw)
        r = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])
        np.testing.assert_allclose(r, rotation_zyx(roll, pitch, yaw), atol=1e-12)


def test_two_sigma_ellipse_axes() -> None:
    # σx = 0.02 m, σy = 0.05 m rotated by 30°: the 2-σ ellipse has semi-axes 0.04 and 0.10 m.
    a = math.radians(30)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    cov = rot @ np.diag([0.02**2, 0.05**2]) @ rot.T
    pts = uncertainty_ellipse(cov, (1.0, 2.0), k=2.0, n=360)
    local = (pts - [1.0, 2.0]) @ rot
    assert np.max(np.abs(local[:, 0])) == pytest.approx(0.04, rel=1e-3)
    assert np.max(np.abs(local[:, 1])) == pytest.approx(0.10, rel=1e-3)
    # Every point lies on the Mahalanobis distance 2 contour.
    d = np.einsum("ni,ij,nj->n", pts - [1.0, 2.0], np.linalg.inv(cov), pts - [1.0, 2.0])
    np.testing.assert_allclose(np.sqrt(d), 2.0, rtol=1e-9)


def test_swept_grid_marks_a_swath() -> None:
    field = np.array([[0, 0], [4, 0], [4, 3], [0, 3]], float)
    grid = SweptGrid.covering(field, cell=0.05, pad=0.0)
    mask = np.zeros(grid.shape, bool)
    track = np.column_stack([np.linspace(0.5, 3.5, 200), np.full(200, 1.5)])
    grid.mark(mask, track, radius=0.375)
    area = mask.sum() * grid.cell**2
    # A 3 m pass with a 0.75 m swath plus two half discs: 3 × 0.75 + π 0.375² ≈ 2.69 m².
    assert area == pytest.approx(3 * 0.75 + math.pi * 0.375**2, rel=0.05)


def test_ground_hit() -> None:
    assert ground_hit((0, 0, 2), (1, 0, -1)) == pytest.approx((2.0, 0.0))
    assert ground_hit((0, 0, 2), (1, 0, 1)) is None
    assert ground_hit((0, 0, 2), (1, 0, 0)) is None


def test_clamp_setpoint_and_bad_mode() -> None:
    p = TeleopParams()
    sp = clamp_setpoint(TeleopSetpoint(3 * math.pi / 2, 1.0, -5.0, "crab"), p)
    assert sp.crab_angle == pytest.approx(-math.pi / 2)
    assert sp.speed == p.max_speed and sp.yaw_rate == -p.max_yaw_rate
    with pytest.raises(ValueError, match="mode"):
        clamp_setpoint(TeleopSetpoint(mode="gallop"), p)
    with pytest.raises(ValueError, match="period"):
        TeleopParams(period=0.6).validate()


def test_streamer_sends_only_while_engaged_and_stops_for_its_owner() -> None:
    sent: list[tuple[str, TeleopSetpoint]] = []
    got_one = threading.Event()

    def send(rid: str, sp: TeleopSetpoint) -> None:
        sent.append((rid, sp))
        got_one.set()

    s = TeleopStreamer(send, TeleopParams(period=0.02))
    try:
        s.set_setpoint(TeleopSetpoint(speed=0.04))
        time.sleep(0.1)
        assert sent == []  # never streams unless engaged
        s.engage("r1", owner=5)
        assert got_one.wait(2.0)
        assert not s.owner_gone(6)  # another page closing does not stop the driver
        assert s.engaged_to == "r1"
        assert s.owner_gone(5)
        assert s.engaged_to is None
        time.sleep(0.1)
        n = len(sent)
        time.sleep(0.2)
        assert len(sent) == n  # released: nothing more is sent
        assert all(r == "r1" and sp.speed == 0.04 for r, sp in sent)
    finally:
        s.close()


def test_gait_diagram_rows_follow_support() -> None:
    sup_a = np.array([1, 0, 0, 1, 1, 0], bool)  # tripod 1 (FL MR RL) on the ground
    sup_b = ~sup_a
    hist = [(0.1 * i, sup_a if i < 10 else sup_b) for i in range(20)]
    img = gait_diagram(hist, width=40)
    assert img.shape == (84, 40, 3)
    dark = img[7::14, :, 0] < 100  # centre pixel row of each leg
    np.testing.assert_array_equal(dark[:, 5], sup_a)
    np.testing.assert_array_equal(dark[:, 35], sup_b)


def test_preview_split_keeps_every_segment() -> None:
    field = [(0, 0), (4, 0), (4, 3), (0, 3)]
    path = plan_coverage(field, CoverageParams(swath_m=0.75))
    sweep, transit = split_by_kind(path)
    n_sweep = sum(len(p) - 1 for p in sweep)
    n_transit = sum(len(p) - 1 for p in transit)
    assert n_sweep == sum(s.kind is SegmentKind.SWEEP for s in path.segments)
    assert n_sweep + n_transit == len(path.segments)
    total = sum(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in sweep + transit)
    assert total == pytest.approx(path.length)


def test_format_duration() -> None:
    assert format_duration(59.6) == "1:00"
    assert format_duration(3725) == "1:02:05"


def test_parse_vertex_text() -> None:
    from operator_ui.panels.fields import parse_vertex_text

    assert parse_vertex_text("0, 0\n4 0\n\n4,3; 0,3") == [(0, 0), (4, 0), (4, 3), (0, 3)]
    with pytest.raises(ValueError, match="line 2"):
        parse_vertex_text("0, 0\n4, x\n")
    with pytest.raises(ValueError, match="line 1"):
        parse_vertex_text("1, 2, 3")


def test_terrain_mesh_of_a_slope_is_the_slope_with_upward_faces() -> None:
    # A 3° slope rising east sampled on a 4 × 3 grid, 0.5 m spacing.
    nx, ny, dx, dy = 4, 3, 0.5, 0.5
    xs = -1.0 + dx * np.arange(nx)
    heights = np.tile(np.tan(np.radians(3.0)) * xs, ny)
    v, f = terrain_mesh(-1.0, 2.0, dx, dy, nx, ny, heights.tolist())
    assert v.shape == (12, 3) and f.shape == (2 * 3 * 2, 3)
    np.testing.assert_allclose(v[:, 2], np.tan(np.radians(3.0)) * v[:, 0], atol=1e-6)
    np.testing.assert_allclose(v[nx + 1], (-0.5, 2.5, np.tan(np.radians(3.0)) * -0.5),
                               atol=1e-6)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    normals = np.cross(b - a, c - a)
    assert np.all(normals[:, 2] > 0)  # counter-clockwise from above: lit from above
    # Every cell is covered by its two triangles: total area = the grid's plan area.
    assert math.isclose(0.5 * normals[:, 2].sum(), (nx - 1) * dx * (ny - 1) * dy, rel_tol=1e-6)
    with pytest.raises(ValueError, match="nx\\*ny heights"):
        terrain_mesh(0.0, 0.0, 1.0, 1.0, 3, 3, [0.0] * 8)


def test_zone_segments_draw_disc_and_safety_circle_by_source() -> None:
    zones = [(1.0, 2.0, 0.05, 0.15, "alarm"), (3.0, 0.0, 0.1, 0.1, "touchdown_failed")]
    segs, cols = zone_segments(zones, n=24)
    assert segs.shape == (3 * 24, 2, 3) and cols.shape == segs.shape
    r = np.hypot(segs[:48, :, 0] - 1.0, segs[:48, :, 1] - 2.0)
    np.testing.assert_allclose(np.sort(np.unique(np.round(r, 9))), [0.05, 0.15])
    assert (cols[:48] == ZONE_COLOURS["alarm"]).all()
    assert (cols[48:] == ZONE_COLOURS["touchdown_failed"]).all()
    empty, ecols = zone_segments([])
    assert empty.shape == (0, 2, 3) and ecols.shape == (0, 2, 3)
