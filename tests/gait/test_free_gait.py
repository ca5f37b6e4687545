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


def carried(pose: BodyPose, v: tuple, dt: float) -> BodyPose:
    """``pose`` after ``dt`` [s] of the body twist ``v`` the gait applied (yaw held: these
    tests walk straight)."""
    return BodyPose(pose.x + v[0] * dt, pose.y + v[1] * dt, pose.z + v[2] * dt,
                    pose.roll + v[3] * dt, pose.pitch + v[4] * dt)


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
          speed: float = 0.025, dt: float = 0.1, world_feet: list | None = None,
          bump: tuple[float, float, float, float] | None = None) -> list:
    """Open-loop drive with scripted contacts (module docstring); ``world_feet`` collects
    the feet's world points (6, 3) of every tick; ``bump`` (x, y, radius, height) [m] a flat
    -topped bump the contacts read (the gait does not know it)."""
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
        if world_feet is not None:
            world_feet.append(world)
        ground = np.zeros(6)
        if bump is not None:
            on = np.hypot(world[:, 0] - bump[0], world[:, 1] - bump[1]) <= bump[2]
            ground[on] = bump[3]
        contact = world[:, 2] <= ground + 1e-9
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


def _swings(world_feet: list, leg: int) -> list[tuple[int, int]]:
    """(lift-off tick, touchdown tick) of each transfer of ``leg`` in a ``drive`` trace."""
    air = np.array([w[leg, 2] > 1e-9 for w in world_feet], int)
    return list(zip(np.flatnonzero(np.diff(air) == 1) + 1,
                    np.flatnonzero(np.diff(air) == -1) + 1, strict=False))


def _first_fr_swing(params: GaitParams) -> tuple[list, int, int, np.ndarray]:
    """FR's first swing on flat ground, no zones (the second tripod's first transfer: a full
    stride, 0.38 m): the ``drive`` trace, its lift-off and touchdown ticks and the middle of
    its way (world). It crosses that middle at H_3/2 (the thesis's phase 2)."""
    free: list = []
    drive(FreeGait(ROBOT, params, TerrainMap()), None, 10.0, world_feet=free)
    up, down = _swings(free, 1)[0]
    fr = np.array([w[1] for w in free])
    mid = 0.5 * (fr[up - 1] + fr[down])
    crossing = up + int(np.argmin(np.hypot(*(fr[up:down, :2] - mid[:2]).T)))
    assert fr[crossing, 2] == pytest.approx(params.max_descent / 2, abs=0.005)
    return free, up, down, mid


def test_a_foot_swinging_over_a_zone_keeps_its_lift_height_until_it_is_past() -> None:
    """Phase 2 goes down to H_3/2 above the target's ground at once (3.6); over a safety
    disc the foot keeps its lift height H_1 and goes down only in the last ticks (on rough
    ground a foot at H_3/2 struck a bump inside a mine's radius, docs/coverage.md §6)."""
    params = GaitParams()
    leg = 1
    free, up, down, mid = _first_fr_swing(params)
    fr = np.array([w[leg] for w in free])

    terrain = TerrainMap()
    terrain.add_forbidden(float(mid[0]), float(mid[1]), 0.02, 0.04)  # its disc over the way only
    near: list = []
    drive(FreeGait(ROBOT, params, terrain), None, 10.0, world_feet=near)
    fr = np.array([w[leg] for w in near])
    over = np.hypot(fr[:, 0] - mid[0], fr[:, 1] - mid[1]) < 0.04 + params.placement_margin
    assert over.any() and (fr[over, 2] > 1e-9).all()  # it passed the disc in the air ...
    assert fr[over, 2].min() >= params.lift_height - 1e-6  # ... at its lift height
    # ... and landed on the tick it did without the zone, where it did.
    up2, down2 = _swings(near, leg)[0]
    assert (up2, down2) == (up, down)
    assert fr[down2] == pytest.approx(np.array([w[leg] for w in free])[down], abs=1e-6)


def test_a_tripod_with_a_leg_that_has_nowhere_to_land_is_not_lifted() -> None:
    """A zone's safety disc over a leg's whole work volume: lifted, the leg could only come
    back where it stood, and the body walks on in phase 1 — its foothold out of reach, the
    tripod hung in the air for good (MuJoCo, the 6 m × 5 m survey, seed 8). The tripod stays
    down; the body walks on while it has travel, then stops for the foothold on six feet."""
    params = GaitParams()
    free = drive(FreeGait(ROBOT, params, TerrainMap()), None, 4.0)
    assert any(o.phases[3] != LegPhase.SUPPORT for o in free)  # without the zone it lifts

    # MR's volume (x in [-0.18, 0.18], y in [-0.56, -0.44]) is in the disc wherever its
    # 0.18 m of travel takes the body; FR's and RR's keep free ground beyond it.
    terrain = TerrainMap()
    terrain.add_forbidden(0.18, -0.5, 0.05, 0.37)
    outs = drive(FreeGait(ROBOT, params, terrain), None, 20.0)
    assert all(o.phases[k] == LegPhase.SUPPORT for o in outs for k in TRIPODS[0])
    said = {e for o in outs for e in o.events if "not lifted" in e}
    assert said == {"tripod 1 not lifted: the whole work volume of MR lies in a zone's "
                    "safety disc"}
    assert outs[-1].stop_reason == StopReason.NO_FOOTHOLD
    assert outs[-1].support.all()
    # It walked on first: MR's foot went back most of its volume (0 → −0.16 of −0.18 m).
    assert outs[-1].feet_body[3, 0] < -0.15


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
        pose = carried(pose, v, dt)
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


def test_a_tripod_whose_liftoff_footholds_became_forbidden_lands_on_the_nearest_free_ground():
    # The 6 m × 5 m survey, seed 0 (kinematic): a provisional zone was laid over where a
    # lifted tripod's feet had stood, the search found no foothold ahead, and going back to
    # the lift-off footholds was refused because they were now forbidden: the tripod stayed
    # in the air and every back-out failed, for good. It now lands on the nearest ground of
    # each work volume that is not forbidden, and the robot stands on six feet.
    terrain = TerrainMap()
    gait = FreeGait(ROBOT, GaitParams(), terrain)
    pose = BodyPose(0.0, 0.0, ROBOT.standing_height)
    feet = ROBOT.nominal_feet()
    dt, laid, events, touchdowns = 0.1, None, [], []
    for n in range(120):
        contact = pose.to_world(feet)[:, 2] <= 1e-9
        out = gait.step(GaitCommand(speed=0.05 if n >= 5 else 0.0),
                        sensed(n * dt, feet, pose, contact), dt)
        events += list(out.events)
        touchdowns += [f for f in out.touchdowns if laid is not None]
        if laid is None and any(p != LegPhase.SUPPORT for p in out.phases):
            # Over each lifted leg's volume, all but its rear 6 cm (the body walks on
            # 3.5 cm in phase 1): no foothold ahead gives travel, the lift-off point is in
            # the zone.
            laid = TRIPODS[gait.transfers_started[0][1]]
            for leg in laid:
                (x0, _), (y0, y1) = ROBOT.work_volumes[leg].x_range, \
                    ROBOT.work_volumes[leg].y_range
                c = pose.to_world(np.array([[x0 + 0.06 + 0.3, 0.5 * (y0 + y1), 0.0]]))[0]
                terrain.add_forbidden(float(c[0]), float(c[1]), 0.05, 0.3, source="alarm")
            lifted_from = pose.to_world(feet)[list(laid), :2]
            assert terrain.forbidden(lifted_from, 0.0).all()
        v = out.body_velocity
        pose = carried(pose, v, dt)
        feet = out.feet_body
        if laid is not None and {f.leg for f in touchdowns} >= set(laid):
            break
    assert laid is not None
    assert any("returns to the footholds it lifted off from" in e for e in events), events
    assert {f.leg for f in touchdowns} >= set(laid), "the tripod never came down"
    for f in touchdowns:
        assert not terrain.forbidden(np.array([f.position[:2]]), 0.0).any(), f


def test_a_tripod_whose_whole_reach_is_forbidden_steps_the_body_back_to_its_footholds():
    # The station's stuck journey (a row of alarms across a lane): walking past a zone, a
    # lifted middle foot found every point of its work volume inside the zone's safety disc
    # — the body had walked on 2–4 cm in phase 1, so its lift-off foothold was behind the
    # volume's rear wall — and the tripod stayed in the air for good, the robot stuck at a
    # spot no re-plan left. Now the body steps back until the lift-off footholds are in
    # reach again and the tripod lands on them; the robot stands on six feet.
    terrain = TerrainMap()
    feet = ROBOT.nominal_feet()
    first = list(TRIPODS[0])
    for leg in first:  # at their volumes' rear walls: this tripod lifts first
        feet[leg, 0] = ROBOT.work_volumes[leg].x_range[0] + 0.005
    gait = FreeGait(ROBOT, GaitParams(), terrain, initial_feet_body=feet)
    pose = BodyPose(0.0, 0.0, ROBOT.standing_height)
    dt, laid, events, lifted_from, x_lift = 0.1, None, [], None, 0.0
    back = 0.0
    for n in range(400):
        contact = pose.to_world(feet)[:, 2] <= 1e-9
        out = gait.step(GaitCommand(speed=0.05 if n >= 5 else 0.0),
                        sensed(n * dt, feet, pose, contact), dt)
        events += list(out.events)
        if laid is None and any(p != LegPhase.SUPPORT for p in out.phases):
            laid = first
            assert list(TRIPODS[gait.transfers_started[0][1]]) == first
            lifted_from = pose.to_world(feet)[laid, :2]
            x_lift = pose.x
            # Small discs on a 4 cm grid over each lifted leg's volume from 2 cm ahead of
            # its foothold (the body walks on more than that in phase 1) to beyond its
            # front: the foothold, behind, stays free.
            for leg in laid:
                wv = ROBOT.work_volumes[leg]
                for x in np.arange(wv.x_range[0] + 0.045, wv.x_range[1] + 0.1, 0.04):
                    for y in np.arange(wv.y_range[0] - 0.04, wv.y_range[1] + 0.0401, 0.04):
                        terrain.add_forbidden(pose.x + x, pose.y + y, 0.01, 0.03)
            assert not terrain.forbidden(lifted_from, 0.005).any()
        v = out.body_velocity
        if laid is not None and v[0] < 0:
            back += -v[0] * dt
        pose = carried(pose, v, dt)
        feet = out.feet_body
        if laid is not None and all(p == LegPhase.SUPPORT for p in out.phases):
            break
    assert laid is not None and lifted_from is not None
    assert any("out of reach of its lift-off footholds" in e for e in events), events
    assert all(p == LegPhase.SUPPORT for p in gait.phases), "the tripod never came down"
    assert back > 0.01  # the body stepped back ...
    assert pose.x <= x_lift + 0.02  # ... to within reach of where the tripod lifted off
    # Down at (or, once free ground is in reach, just ahead of) its own footholds.
    down = pose.to_world(feet)[laid, :2]
    assert np.all(np.hypot(*(down - lifted_from).T) < 0.015), (down, lifted_from)
    assert not terrain.forbidden(down, 0.0).any()


def test_a_leg_whose_stride_band_is_forbidden_keeps_its_foothold_while_the_others_step():
    # A middle foot beside an alarm, on a walk away from it: every landing point of its
    # stride lay in the zone's safety disc, but where it stood was free. The search found no
    # triple, the tripod went back down and lifted again, for good. Now that leg may land
    # back on its foothold (a zero stride) while the other two step, and the body walks on.
    terrain = TerrainMap()
    dt, laid, events, touchdowns, leg, home = 0.1, None, [], [], 3, None
    feet = ROBOT.nominal_feet()
    feet[leg, :2] += (0.031, 0.023)  # off the candidates' pattern
    gait = FreeGait(ROBOT, GaitParams(), terrain, initial_feet_body=feet)
    pose = BodyPose(0.0, 0.0, ROBOT.standing_height)
    for n in range(200):
        contact = pose.to_world(feet)[:, 2] <= 1e-9
        out = gait.step(GaitCommand(speed=0.05 if n >= 5 else 0.0),
                        sensed(n * dt, feet, pose, contact), dt)
        events += list(out.events)
        if laid is not None:
            touchdowns += list(out.touchdowns)
        if laid is None and any(p != LegPhase.SUPPORT for p in out.phases):
            laid = list(TRIPODS[gait.transfers_started[0][1]])
            assert leg in laid
            home = pose.to_world(feet)[leg, :2]
            # Small discs on a 4 cm grid over the middle leg's volume and beyond, but for
            # a hole of 5 mm around its foothold.
            wv = ROBOT.work_volumes[leg]
            for x in np.arange(wv.x_range[0] - 0.1, wv.x_range[1] + 0.1001, 0.02):
                for y in np.arange(wv.y_range[0] - 0.04, wv.y_range[1] + 0.0401, 0.02):
                    c = pose.to_world(np.array([[x, y, 0.0]]))[0, :2]
                    if np.hypot(*(c - home)) > 0.04:
                        terrain.add_forbidden(float(c[0]), float(c[1]), 0.01, 0.03)
            assert not terrain.forbidden(home[None], 0.005).any()
        v = out.body_velocity
        pose = carried(pose, v, dt)
        feet = out.feet_body
        if laid is not None and {f.leg for f in touchdowns} >= set(laid):
            break
    assert laid is not None and home is not None
    assert not any("returns to the footholds" in e for e in events), events
    down = {f.leg: np.asarray(f.position[:2]) for f in touchdowns}
    assert set(down) >= set(laid), "the tripod never came down"
    assert np.hypot(*(down[leg] - home)) < 0.02  # back on its own foothold
    for other in set(laid) - {leg}:
        assert down[other][0] - pose.x > ROBOT.work_volumes[other].x_range[0] + 0.1
    assert not terrain.forbidden(np.array(list(down.values())), 0.0).any()


def _walk_with_slide(gait: FreeGait, slide: tuple[float, float], doubt_s: float | None,
                     zone_at_landing: bool) -> tuple[list, list, np.ndarray | None]:
    """Walk until the first tripod is in phase 2, then let the body slide by ``slide``
    (x, y) [m] unseen (the believed pose stays, the true one moves), say the pose is in
    doubt for ``doubt_s`` [s], then correct the believed pose to the true one (a re-fix;
    None: neither, the slide is never seen).
    Contacts come from the true pose over flat ground. With ``zone_at_landing`` a zone is
    laid where, without a doubt, the first leg still in the air would land (found on a
    copy of the gait). Returns the outputs, the true world feet of every tick and that
    landing point."""
    import copy

    dt = 0.1
    believed = true = BodyPose(0.0, 0.0, ROBOT.standing_height)
    feet = ROBOT.nominal_feet()
    contact = np.ones(6, bool)
    outs: list = []
    world: list = []
    landing = None
    slid_at = doubt_end = None
    for n in range(400):
        t = n * dt
        if slid_at is None and gait._tr is not None and gait._tr.stage == "move":
            slid_at, doubt_end = t, None if doubt_s is None else t + doubt_s
            true = BodyPose(true.x + slide[0], true.y + slide[1], true.z)
            if zone_at_landing:
                ghost = copy.deepcopy(gait)
                leg = next(lg for k, lg in enumerate(ghost._tr.legs)
                           if not ghost._tr.landed[k])
                g_feet, g_contact, g_b, g_t = feet.copy(), contact.copy(), believed, true
                for m in range(100):
                    o = ghost.step(GaitCommand(speed=0.025),
                                   sensed(t + m * dt, g_feet, g_b, g_contact), dt)
                    g_b, g_t = carried(g_b, o.body_velocity, dt), carried(g_t, o.body_velocity, dt)
                    g_feet = o.feet_body
                    w = g_t.to_world(g_feet)
                    g_contact = w[:, 2] <= 1e-9
                    if any(f.leg == leg for f in o.touchdowns):
                        landing = w[leg]
                        break
                assert landing is not None
                gait.terrain.add_forbidden(float(landing[0]), float(landing[1]), 0.04, 0.06)
        doubt = doubt_end is not None and t < doubt_end
        if doubt_end is not None and t >= doubt_end:
            believed = true  # the re-fix
        s = SensedState(t=t, pose=believed, feet_body=feet, contact=contact, pose_doubt=doubt)
        out = gait.step(GaitCommand(speed=0.025), s, dt)
        outs.append((t, doubt, out))
        v = out.body_velocity
        believed = carried(believed, v, dt)
        true = carried(true, v, dt)
        feet = out.feet_body
        w = true.to_world(feet)
        world.append(w)
        contact = w[:, 2] <= 1e-9
        if slid_at is not None and t > slid_at + (doubt_s or 0.0) + 10.0:
            break
    return outs, world, landing


def test_a_tripod_in_the_air_holds_its_feet_up_while_the_pose_is_in_doubt() -> None:
    """The body slid 0.12 m unseen with a tripod in phase 2 (MuJoCo's rough ground, the L
    field, seed 0: a foot then came down 3.5 cm from an alarmed mine's centre, its target
    riding in the body frame). While the robot is stopped for its localization the feet in
    the air stand still and do not touch down; once the pose is corrected their targets are
    checked at the corrected pose and, one now on the zone, searched again: they land off
    it."""
    params = GaitParams()
    slide = (-0.12, 0.0)
    # Without the doubt the leg lands on the zone laid where it would land (the gap).
    outs, world, landing = _walk_with_slide(FreeGait(ROBOT, params, TerrainMap()), slide,
                                            None, zone_at_landing=True)
    assert landing is not None
    near = [np.hypot(w[:, 0] - landing[0], w[:, 1] - landing[1]) for w in world]
    assert min(float(d.min()) for d in near) < 1e-6

    terrain = TerrainMap()
    outs, world, landing = _walk_with_slide(FreeGait(ROBOT, params, terrain), slide, 3.0,
                                            zone_at_landing=True)
    assert landing is not None
    doubt_ticks = [k for k, (_, d, _) in enumerate(outs) if d]
    assert len(doubt_ticks) == 30
    held = [outs[k][2] for k in doubt_ticks]
    assert all(o.stop_reason == StopReason.POSE_DOUBT and not o.touchdowns for o in held)
    assert all(o.body_velocity == (0.0,) * 6 for o in held)
    air = ~held[0].support
    assert air.any()
    still = np.array([o.feet_body[air] for o in held])
    assert np.abs(still - still[0]).max() < 1e-12  # held where they were, in the air
    assert (held[0].feet_body[air, 2] > ROBOT.nominal_feet()[air, 2] + 0.01).all()
    events = [e for _, _, o in outs for e in o.events]
    assert any(e.startswith("pose in doubt: tripod") for e in events)
    assert any(e.startswith("pose trusted again: a foothold of tripod") and
               e.endswith("its feet rise and search again") for e in events)
    # After the re-fix the tripod lands, every foot off the zone's safety disc.
    after = [o for _, d, o in outs[doubt_ticks[-1] + 1:]]
    down = {f.leg for o in after for f in o.touchdowns}
    assert set(np.flatnonzero(air)) <= down
    for w in world:
        on = w[:, 2] <= 1e-9
        d = np.hypot(w[on, 0] - landing[0], w[on, 1] - landing[1])
        assert (d > 0.06).all()


def test_a_foot_that_strikes_a_bump_in_phase_2_lifts_clear_instead_of_pushing_on() -> None:
    """Phase 2 moves a foot at H_3/2 above the ground the map estimates (3.6); a bump on the
    way closes its contact. Pushed on, a position-controlled foot held by the ground drives
    the body (MuJoCo's rough ground, the L field, seed 0: RR dragged the body and its support
    feet 0.19 m). It goes with the ground and rises until clear, keeps that height, and lands
    on its foothold."""
    params = GaitParams()
    leg = 1
    free, up, down, mid = _first_fr_swing(params)
    assert 0.05 > params.max_descent / 2  # the bump below is higher than its phase-2 height

    world: list = []
    outs = drive(FreeGait(ROBOT, params, TerrainMap()), None, 12.0, world_feet=world,
                 bump=(float(mid[0]), float(mid[1]), 0.03, 0.05))
    fr = np.array([w[leg] for w in world])
    over = np.hypot(fr[:, 0] - mid[0], fr[:, 1] - mid[1]) <= 0.03
    hit = int(np.flatnonzero(over & (fr[:, 2] <= 0.05 + 1e-9))[0])
    # From the tick it read the bump, it stays with the ground while it rises clear ...
    assert fr[hit + 1, :2] == pytest.approx(fr[hit, :2], abs=1e-9)
    assert fr[hit + 1, 2] > fr[hit, 2]
    # ... never goes deeper into it than the one tick it took to read the contact ...
    assert fr[over, 2].min() >= 0.05 - params.move_speed * 0.1
    assert not (over[hit + 2:] & (fr[hit + 2:, 2] < 0.05)).any()
    events = [e for o in outs for e in o.events]
    assert any(e.startswith("FR struck the ground") and e.endswith("lifted clear")
               for e in events)
    # ... and lands where it would have without the bump.
    up2, down2 = _swings(world, leg)[0]
    assert fr[down2, :2] == pytest.approx(np.array([w[leg] for w in free])[down, :2],
                                          abs=1e-6)


def _walk(gait: FreeGait, ticks: int, hook=None, stuck_contact: int | None = None,
          doubt=None) -> tuple[list, list]:
    """Open-loop drive over flat ground (as ``drive``) with ``hook(n, gait, pose)`` called
    before each tick, the contact switch of leg ``stuck_contact`` stuck closed from the
    first transfer on, and ``doubt(n)`` the tick's ``pose_doubt``. Returns the outputs and
    the world feet of every tick."""
    dt = 0.1
    pose = BodyPose(0.0, 0.0, ROBOT.standing_height)
    feet = ROBOT.nominal_feet()
    contact = np.ones(6, bool)
    outs, world = [], []
    for n in range(ticks):
        if hook is not None:
            hook(n, gait, pose)
        s = SensedState(t=n * dt, pose=pose, feet_body=feet, contact=contact,
                        pose_doubt=bool(doubt(n)) if doubt is not None else False)
        out = gait.step(GaitCommand(speed=0.025), s, dt)
        outs.append(out)
        pose = carried(pose, out.body_velocity, dt)
        feet = out.feet_body
        w = pose.to_world(feet)
        world.append(w)
        contact = w[:, 2] <= 1e-9
        if stuck_contact is not None and gait.transfers_started:
            contact[stuck_contact] = True
    return outs, world


def test_a_zone_laid_over_a_foothold_in_phase_2_sends_the_feet_up_to_search_again() -> None:
    """An alarm located while a tripod is in the air lays its zone at once; a foot whose
    target it now covers does not land there (the landing itself checks nothing)."""
    params = GaitParams()
    laid: list = []

    def lay(n: int, gait: FreeGait, pose: BodyPose) -> None:
        tr = gait._tr
        if not laid and tr is not None and tr.stage == "move":
            k = next(k for k in range(3) if not tr.landed[k])
            wx, wy, _ = pose.to_world(tr.target[k])
            gait.terrain.add_forbidden(float(wx), float(wy), 0.03, 0.05, source="alarm")
            laid.append((wx, wy))

    outs, world = _walk(FreeGait(ROBOT, params, TerrainMap()), 300, hook=lay)
    assert laid
    wx, wy = laid[0]
    for w in world:
        on = w[:, 2] <= 1e-9
        assert (np.hypot(w[on, 0] - wx, w[on, 1] - wy) > 0.05 + params.placement_margin
                - 1e-9).all()
    events = [e for o in outs for e in o.events]
    assert any(e.startswith("a zone now covers a foothold of tripod") for e in events)
    assert len({f.leg for o in outs for f in o.touchdowns}) == 6  # and it walks on


def test_a_contact_switch_stuck_closed_in_the_air_ends_in_a_failed_touchdown() -> None:
    """A foot lifted as high as it goes with its contact still closed (a switch stuck
    closed, ground it cannot clear) does not stand in the air for good: a touchdown
    failure (3.9.3), a zone where it is, and the search goes on."""
    params = GaitParams()
    outs, _ = _walk(FreeGait(ROBOT, params, TerrainMap()), 200, stuck_contact=1)
    events = [e for o in outs for e in o.events]
    assert any(e.startswith("touchdown failed: FR met ground it cannot clear") for e in events)
    assert any(o.stop_reason == StopReason.STUMBLE for o in outs)


def test_a_doubt_that_flickers_does_not_hold_a_tripod_in_the_air_for_good() -> None:
    """A protection level hovering at its alert limit flips the stop on and off, a tick at
    a time: the feet in the air stand still for the tick and go on where they stopped (a
    first version lifted them back up at each doubt: one doubt tick a second held the
    tripod in the air for good)."""
    params = GaitParams()
    outs, _ = _walk(FreeGait(ROBOT, params, TerrainMap()), 400,
                    doubt=lambda n: n >= 60 and n % 10 == 0)
    assert any(o.stop_reason == StopReason.POSE_DOUBT for o in outs)
    later = {f.leg for o in outs[200:] for f in o.touchdowns}
    assert later == set(range(6))


def test_a_foot_that_meets_higher_ground_at_its_foothold_lands_there() -> None:
    """Ground higher than the map's at the foothold itself closes the contact in phase 2
    within ``_STUMBLE_LAND_M`` of the target: the foot has landed (on ground the search
    allows), it is not lifted off it again."""
    params = GaitParams()
    free, up, down, mid = _first_fr_swing(params)
    target = free[down][1]
    world: list = []
    outs = drive(FreeGait(ROBOT, params, TerrainMap()), None, 12.0, world_feet=world,
                 bump=(float(target[0]), float(target[1]), 0.03, 0.06))
    td = [f for o in outs for f in o.touchdowns if f.leg == 1]
    assert td
    first = np.array(td[0].position)
    assert np.hypot(*(first[:2] - target[:2])) <= 0.02 + 1e-9
    fr = np.array([w[1] for w in world])
    k = int(round(td[0].t / 0.1))
    assert fr[k, 2] >= 0.06 - params.move_speed * 0.1  # on the bump, not pushed into it
    assert not any("touchdown failed" in e for o in outs for e in o.events)
