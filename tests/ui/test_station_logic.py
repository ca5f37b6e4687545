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


def test_swept_grid_shades_the_robots_swept_polygons() -> None:
    # The robot publishes its swept ground as polygons (the detector head's real tracks);
    # the station shades the cells whose centre they hold: a 3 m × 1.31 m strip and, apart,
    # a disc of 0.2 m radius.
    field = np.array([[0, 0], [4, 0], [4, 3], [0, 3]], float)
    grid = SweptGrid.covering(field, cell=0.05, pad=0.0)
    mask = np.zeros(grid.shape, bool)
    strip = np.array([[0.5, 0.845], [3.5, 0.845], [3.5, 2.155], [0.5, 2.155]])
    disc = np.column_stack([3.7 + 0.2 * np.cos(np.linspace(0, 2 * np.pi, 64)),
                            0.4 + 0.2 * np.sin(np.linspace(0, 2 * np.pi, 64))])
    grid.mark_polygons(mask, [strip, disc])
    area = mask.sum() * grid.cell**2
    assert area == pytest.approx(3 * 1.31 + math.pi * 0.2**2, rel=0.03)
    # Outside them nothing is shaded: a cell centre at (0.2, 0.2) is not swept.
    assert not mask[int(0.2 / 0.05), int(0.2 / 0.05)]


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


# ----------------------------------------------------------------------------- issue 17
def test_swath_bound_is_the_arm_sweep_with_the_detector_overlap() -> None:
    from operator_ui.bounds import margin_bound, max_swath_m, station_bounds
    from robot_server.planning import survey

    # The robot's own bound (2 (h − edge − e) = 1.042 m), rounded down to the centimetre.
    assert max_swath_m() == 1.04 == math.floor(survey.max_swath_m() * 100) / 100
    b = station_bounds()
    assert b["swath"].check(0.75) is None
    for bad in (-1, 0, 0.1, 5.0, float("nan")):
        assert b["swath"].check(bad) is not None
    assert "Mission speed 1000 m/s refused" in b["speed"].check(1000)
    assert margin_bound(0.75).check(-5) .startswith("Margin -5 m refused: must be in [0, 0.375]")
    assert margin_bound(0.75).check(0.375) is None


def test_import_datum_near_far_and_swapped() -> None:
    from operator_ui.fieldcheck import check_local, import_datum, latlon_to_local_checked
    from protocol.geo import Datum

    form = Datum()
    ring = [form.local_to_latlon(x, y)[::-1] for x, y in [(0, 0), (4, 0), (4, 3), (0, 3)]]
    assert import_datum(form, ring, keep=False).datum == form  # near: the form's datum
    swapped = [(lat, lon) for lon, lat in ring]
    with pytest.raises(ValueError, match="look swapped"):
        import_datum(form, swapped, keep=False)
    far = [form.local_to_latlon(20_000 + x, y)[::-1] for x, y in [(0, 0), (4, 0), (4, 3)]]
    got = import_datum(form, far, keep=False)
    assert got.datum.epsg == 32630 and "20.0 km away" in got.warning
    x, y = got.datum.latlon_to_local(*far[0][::-1])
    assert 0 <= x < 1 and 0 <= y < 1  # origin at the south-west corner (floor to 1 m)
    with pytest.raises(ValueError, match="not this field"):
        import_datum(form, far, keep=True)
    with pytest.raises(ValueError, match="vertex 2 lies"):
        check_local([(0.0, 0.0), (1e12, 0.0)])
    lat, lon = form.local_to_latlon(2.0, 1.0)
    assert latlon_to_local_checked(lat, lon, form) == pytest.approx((2.0, 1.0), abs=1e-6)
    with pytest.raises(ValueError, match="type latitude first"):
        latlon_to_local_checked(lon, lat, form)


def test_geotiff_and_world_file_are_placed_in_the_datum() -> None:
    import io

    import tifffile
    from PIL import Image

    from operator_ui.basemap import parse_world_file, read_geotiff, read_image_with_world_file
    from protocol.geo import Datum

    d = Datum()
    img = np.zeros((50, 100, 3), np.uint8)
    e0, n0, s = d.easting + 10.0, d.northing + 25.0, 0.2  # 20 m × 10 m, top-left corner
    tags = [(33550, "d", 3, (s, s, 0.0), False), (33922, "d", 6, (0, 0, 0, e0, n0, 0), False),
            (34735, "H", 16, (1, 1, 0, 3, 1024, 0, 1, 1, 1025, 0, 1, 1, 3072, 0, 1, 32630),
             False)]
    buf = io.BytesIO()
    tifffile.imwrite(buf, img, photometric="rgb", extratags=tags)
    p = read_geotiff(buf.getvalue(), "t.tif").placement(d)
    assert p.centre == pytest.approx((20.0, 20.0)) and p.yaw == pytest.approx(0.0)
    assert (p.width, p.height) == pytest.approx((20.0, 10.0)) and p.residual_m < 1e-9
    with pytest.raises(ValueError, match="without GeoTIFF tags"):
        b2 = io.BytesIO()
        tifffile.imwrite(b2, img)
        read_geotiff(b2.getvalue())
    # The same image as a PNG + world file (C, F = the top-left pixel's centre).
    png = io.BytesIO()
    Image.fromarray(img).save(png, format="PNG")
    world = f"{s}\n0\n0\n{-s}\n{e0 + s / 2}\n{n0 - s / 2}\n"
    q = read_image_with_world_file(png.getvalue(), world, 32630).placement(d)
    assert q.centre == pytest.approx((20.0, 20.0)) and (q.width, q.height) == pytest.approx(
        (20.0, 10.0))
    with pytest.raises(ValueError, match="6 numbers"):
        parse_world_file("1 2 3")


def test_control_owner_is_one_console_taken_and_released_deliberately() -> None:
    from operator_ui.control import ControlOwners, Owner

    c = ControlOwners()
    a, b = Owner(1, "tab 1"), Owner(2, "tab 2")
    assert c.take("r1", a) is None and c.holds("r1", 1)
    with pytest.raises(PermissionError, match="controlled by tab 1"):
        c.take("r1", b)
    assert not c.release("r1", 2) and c.holds("r1", 1)  # only the owner releases
    assert c.take("r1", b, take_over=True) == a and c.holds("r1", 2)
    c.take("r2", b)
    assert sorted(c.release_all(2)) == ["r1", "r2"] and c.owner("r1") is None


def _state(safety: str, reason: str = "none", body_speed: float = 0.0, stop: str = "none"):
    from protocol import messages as pm

    return pm.RobotState(robot_id="r", t=0, tick=0, seq=0, pose=pm.Pose(x=0, y=0), cov=(0,) * 9,
                         localization="ekf", gait="crab", crab_angle=0, speed=0, yaw_rate=0,
                         body_speed=body_speed, stability_margin=0.1, kinematic_margin=0.1,
                         stop_reason=stop, legs=(), fix_quality=4, hdop=1.0, mission=None,
                         safety=pm.SafetyInfo(state=safety, reason=reason))


def test_drive_status_never_says_driving_while_the_robot_refuses() -> None:
    from operator_ui.panels.drive import drive_status

    def status(st, **kw):
        args = dict(holding=True, rid="r", owner="tab 1", mine=True, state=st,
                    commanded_speed=0.05, commanded_yaw=0.0, since_engage_s=5.0)
        args.update(kw)
        return drive_status(**args)

    kind, text = status(_state("estopped", "estop_station"))
    assert kind == "error" and "DRIVING" not in text and "reset the E-STOP" in text
    kind, text = status(_state("teleop", stop="stability_margin"))
    assert kind == "warn" and "does not move: stability margin" in text
    assert status(_state("teleop", body_speed=0.04))[1].startswith("DRIVING r at 40 mm/s")
    assert "waiting" in status(_state("idle"), since_engage_s=0.2)[1]
    assert "refuses teleop" in status(_state("mission"), since_engage_s=5.0)[1]
    assert "controlled by tab 1" in status(None, holding=False, mine=False)[1]


def test_banner_offers_what_to_do_when_stuck_and_escapes_operator_text() -> None:
    from operator_ui.panels.header import operator_actions, safety_banner_html
    from protocol import messages as pm

    acts = operator_actions("stuck", "stuck", ["silo6-1-7"])
    assert any("Resume" in a for a in acts) and any("re-plan" in a for a in acts)
    assert any("marking its alarm false" in a and "silo6-1-7" in a for a in acts)
    assert any("drive it out by hand" in a for a in acts)
    assert operator_actions("estopped", "estop_station") == [
        "Reset E-STOP (Drive tab) once the area is safe"]
    from operator_ui.panels.header import REASON_TEXT
    assert set(REASON_TEXT) >= set(pm.SAFETY_REASONS)  # every reason in plain words
    html_ = safety_banner_html("r<b>", pm.SafetyInfo(state="stopped", reason="x",
                                                     detail="<img src=x>"), "online", 0.1,
                               "control: you")
    assert "<img" not in html_ and "&lt;img src=x&gt;" in html_ and "r&lt;b&gt;" in html_


def test_stuck_banner_is_short_names_six_blocking_zones_and_its_place_on_the_title() -> None:
    # The header shows ~200 px of the banner before it scrolls (E-STOP sits above it): a
    # robot beside a band of alarms named every zone near its feet, dozens of ids.
    from operator_ui.panels.header import BLOCKING_NAMED, operator_actions, safety_banner_html
    from protocol import messages as pm

    ids = [f"silo6-1-{i}" for i in range(BLOCKING_NAMED + 3)]
    acts = operator_actions("stuck", "no_valid_foothold", ids)
    assert acts[0] == ("release a blocking zone by marking its alarm false (Alarms tab), then "
                       "Resume: " + ", ".join(ids[:BLOCKING_NAMED]) + " and 3 more")
    assert len(acts) == 3 and all(len(a) <= 64 for a in acts[1:])
    assert operator_actions("stuck", "stuck")[0] == "Resume (Mission tab) once the way is clear"
    html_ = safety_banner_html("r", pm.SafetyInfo(state="stuck", reason="no_valid_foothold",
                                                  position=(1.234, 0.5), blocking_zones=ids),
                               "online", 0.1, "control: you")
    assert "r: STUCK at (1.23, 0.50) m<div" in html_ and ids[BLOCKING_NAMED] not in html_


def test_replan_is_offered_to_a_robot_stuck_on_a_coverage_mission_only() -> None:
    import msgspec

    from operator_ui.panels.mission import replan_offered
    from protocol import messages as pm

    def with_mission(st, kind: str, done: bool = False):
        return msgspec.structs.replace(st, mission=pm.MissionProgress(
            mission_id="m-1", kind=kind, segment=3, segments=9, progress=0.3, done=done))

    assert replan_offered(with_mission(_state("stuck", "no_valid_foothold"), "coverage"))
    assert not replan_offered(with_mission(_state("stuck", "no_valid_foothold"), "path"))
    assert not replan_offered(with_mission(_state("mission"), "coverage"))
    assert not replan_offered(with_mission(_state("stuck"), "coverage", done=True))
    assert not replan_offered(_state("stuck")) and not replan_offered(None)


def test_eta_line_is_paused_and_grey_while_the_robot_stops() -> None:
    from operator_ui.panels.mission import eta_html, parse_duration
    from protocol import messages as pm

    mp = pm.MissionProgress(mission_id="m<1>", kind="path", segment=1, segments=5,
                            progress=0.4, eta_s=125.0)
    running = eta_html(mp, "mission", "")
    assert "ETA 2:05" in running and "m&lt;1&gt;" in running
    paused = eta_html(mp, "paused", "paused by an operator")
    assert "ETA paused (robot PAUSED: paused by an operator)" in paused and "#888" in paused
    assert parse_duration("2:05") == 125 and parse_duration("1:02:05") == 3725


def test_fit_view_frames_the_field_below_the_header() -> None:
    from operator_ui.scene import fit_view, project_points

    box = np.array([[0, 0, 0], [4, 0, 0], [4, 3, 0], [0, 3, 0]], float)
    for w, h, top in ((623, 630, 270), (1000, 600, 0)):
        pos, look = fit_view((0, 0), (4, 3), math.radians(75), w, h, top_px=top)
        uv = project_points(box, pos, look, math.radians(75), w, h)
        assert np.all(uv[:, 0] > 0) and np.all(uv[:, 0] < w)
        assert np.all(uv[:, 1] > top) and np.all(uv[:, 1] < h)
        # Not absurdly far: the box spans at least a third of the view's width.
        assert uv[:, 0].max() - uv[:, 0].min() > w / 3


def test_acknowledged_safety_is_kept_until_telemetry_catches_up() -> None:
    import msgspec

    from operator_ui.fleet import Fleet
    from protocol import messages as pm

    f = Fleet()
    old = _state("mission")
    f.update_state("r", old, 1.0)
    f.acknowledge_safety("r", pm.SafetyInfo(state="estopped", reason="estop_station", since=5))
    # A sample sent before the e-stop arrives after the reply: the banner stays ESTOPPED.
    late = msgspec.structs.replace(old, safety=pm.SafetyInfo(state="mission", since=1))
    assert f.update_state("r", late, 2.0).state.safety.state == "estopped"
    new = msgspec.structs.replace(old, safety=pm.SafetyInfo(state="estopped", since=5))
    assert f.update_state("r", new, 3.0).safety_ack is None


def test_integrity_shows_pl_against_al_and_the_alarm_escaped() -> None:
    from dataclasses import replace as replace_est

    import msgspec

    from operator_ui.panels.header import integrity_text, operator_actions, safety_banner_html
    from operator_ui.panels.mission import refix_offered
    from operator_ui.panels.telemetry import integrity_rows
    from protocol import codec
    from protocol import messages as pm
    from robot_server.localization.odometry import PoseEstimate
    from robot_server.server.telemetry import integrity_message

    nan = float("nan")
    est = PoseEstimate(t=1.0, x=0.0, y=0.0, yaw=0.0, P=np.eye(3) * 1e-6,
                       protection_level_m=0.034, alert_limit_m=0.063, mahalanobis2=nan,
                       nis_window=float("inf"), accepted_fixes=12)
    # What the robot sends and the station decodes: non-finite numbers arrive as None.
    st = msgspec.structs.replace(_state("mission"),
                                 integrity=integrity_message(est, refix=True))
    got = codec.decode(codec.encode(st), pm.RobotState).integrity
    assert got.innovation == (None, None) and got.mahalanobis2 is None
    assert got.nis_window is None and got.accepted_fixes == 12
    assert integrity_text(got) == "PL 34 mm / AL 63 mm"
    rows = dict(integrity_rows(got))
    assert rows["Integrity"] == "PL 34 mm / AL 63 mm"
    assert rows["DGPS innovation"] == "–, d² –, window NIS –"
    assert rows["DGPS fixes"].startswith("12 accepted, 0 rejected")
    # Dead reckoning states PL and AL but uses no fix: no DGPS rows; an estimate without an
    # alert limit (the simulator's truth) has no integrity at all.
    dr = integrity_message(est)
    assert not dr.refix_supported
    assert integrity_rows(dr) == [("Integrity", "PL 34 mm / AL 63 mm")]
    truth = PoseEstimate(t=1.0, x=0.0, y=0.0, yaw=0.0, P=np.zeros((3, 3)))
    assert integrity_message(truth) is None and integrity_text(None) == ""
    assert integrity_rows(None) == []

    alarm = "<b>DGPS</b> disagrees with dead reckoning: 5 consecutive fixes rejected"
    bad = msgspec.structs.replace(got, protection_level_m=0.0804, integrity_alarm=alarm,
                                  gated_fixes=5, rejected_fixes=5, consecutive_rejections=5)
    assert integrity_text(bad) == (f"PL 80 mm / AL 63 mm (PL above AL); integrity alarm: "
                                   f"{alarm}")
    safety = pm.SafetyInfo(state="stopped", reason="localization_integrity",
                           detail=f"integrity alarm: {alarm}")
    html_ = safety_banner_html("r", safety, "online", 0.1, "control: you", bad)
    assert "PL 80 mm / AL 63 mm (PL above AL)" in html_
    assert "<b>DGPS" not in html_ and html_.count("&lt;b&gt;DGPS&lt;/b&gt; disagrees") == 1
    # An alarm the reason does not carry (the robot is not in a mission) gets its own line.
    idle = safety_banner_html("r", pm.SafetyInfo(state="idle"), "online", 0.1, "control: you",
                              bad)
    assert html_.count("integrity alarm:") == 1 and "integrity alarm: &lt;b&gt;DGPS" in idle
    assert "control: you · PL 80 mm / AL 63 mm (PL above AL)</div>" in idle
    acts = operator_actions("stopped", "localization_integrity")
    assert any("Accept re-fix (Mission tab)" in a for a in acts)
    assert not any(a.startswith("Resume") for a in acts)  # the robot refuses it meanwhile
    stopped = msgspec.structs.replace(st, safety=safety, integrity=bad)
    assert refix_offered(stopped)
    assert not refix_offered(msgspec.structs.replace(stopped, integrity=None))  # truth
    assert not refix_offered(msgspec.structs.replace(stopped, integrity=dr))  # no re-fix
    assert not refix_offered(st) and not refix_offered(None)
    pending = msgspec.structs.replace(bad, refix_pending=True, integrity_alarm=None)
    assert integrity_text(pending) == ("PL 80 mm / AL 63 mm (PL above AL); re-fix pending "
                                       "(next DGPS fix)")
    # A kilometre mis-fix at millimetre σ: d² ≈ 1e12 saturates at the protocol's bound.
    far = integrity_message(replace_est(est, mahalanobis2=1e12), refix=True)
    assert codec.decode(codec.encode(far), pm.Integrity).mahalanobis2 == 1e9
