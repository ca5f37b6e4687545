"""MujocoBackend behind the hardware port: standing, contact-detected touchdowns, terrain as
height field / plane, obstacles, foot placement, the named effects' sign and size (SPEC §2
phase 3, SPEC §3 dr2, eq. 6.8), determinism."""

import mujoco
import numpy as np
import pytest
from mujoco_scripts import DT, ROBOT, command_feet, lift_tripod, place_foot, tripod_walk

from robot_server.model import TRIPODS
from robot_server.port import BodyPose, HardwarePort
from sim.effects import Backlash, FootSlip
from sim.mujoco_backend import LegCompliance, MujocoBackend, MujocoParams, robot_reach
from sim.world import TerrainSpec, World

ROUGH = TerrainSpec("rough", amplitude_m=0.04, wavelength_m=1.0, seed=7)
WORLD_GEOMS = np.array([1, 0, 0, 0, 0, 0], np.uint8)
"""Ray filter: geom group 0 = terrain and obstacles (the robot is in groups 2 and 3)."""


def test_backend_is_a_hardware_port() -> None:
    assert isinstance(MujocoBackend(World.build()), HardwarePort)


@pytest.mark.parametrize(
    "terrain",
    [TerrainSpec(), TerrainSpec("slope", slope_deg=8.0, direction_deg=30.0), ROUGH],
    ids=["flat", "slope", "rough"],
)
def test_stands_two_seconds_holding_its_height(terrain: TerrainSpec) -> None:
    w = World.build(terrain=terrain)
    b = MujocoBackend(w, start=BodyPose(0.3, -0.2, yaw=0.4))
    f0 = b.read()
    assert f0.contact.all()
    heights = []
    for _ in range(20):
        b.command(f0.joint_angles)
        b.step(DT)
        f = b.read()
        heights.append(f.truth.z - w.height(f.truth_feet).mean())
    # Hip plane over the mean foot height: H_m = 0.30 m, the servos' sag under 57 kg < 5 mm.
    assert np.all(np.abs(np.array(heights) - ROBOT.standing_height) < 0.005)
    assert f.contact.all()
    # No creep, even on 8° (friction 0.9 > tan 8° = 0.14): the settling at the start < 3 mm.
    assert abs(f.truth.yaw - 0.4) < 1e-3
    np.testing.assert_allclose([f.truth.x, f.truth.y], [0.3, -0.2], atol=3e-3)
    if terrain.type == "flat":
        assert max(abs(f.truth.roll), abs(f.truth.pitch)) < 1e-4
    assert f.t == pytest.approx(2.0)


@pytest.mark.parametrize("terrain", [TerrainSpec("slope", slope_deg=8.0), ROUGH],
                         ids=["slope", "rough"])
def test_terrain_surface_is_the_world_height(terrain: TerrainSpec) -> None:
    w = World.build(terrain=terrain, field=[[0, 0], [3, 0], [3, 3], [0, 3]])
    b = MujocoBackend(w)
    rng = np.random.default_rng(3)
    # The height field spans the field grown by the robot's reach (0.77 m) and a 1 m margin.
    pts = rng.uniform(-1.5, 4.5, (40, 2))
    geomid = np.zeros(1, np.int32)
    for p in pts:
        dist = mujoco.mj_ray(b.model, b.data, np.array([p[0], p[1], 3.0]),
                             np.array([0.0, 0.0, -1.0]), WORLD_GEOMS, 1, -1, geomid)
        # Height field: bilinear cells of 2 cm over a surface of 1 m wavelength: < 2 mm.
        assert abs((3.0 - dist) - float(w.height(p))) < 2e-3


def test_height_field_covers_the_planned_path_plus_the_robots_reach() -> None:
    """A foot never leaves the terrain: the height field spans the start and the planned path
    grown by the farthest work-volume corner (hypot(0.42 + 0.18, 0.38 + 0.06) = 0.744 m, plus
    the 0.025 m foot) and ``terrain_margin_m``."""
    assert robot_reach(ROBOT) == pytest.approx(np.hypot(0.60, 0.44) + 0.025, abs=1e-9)
    path = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 1.5]])
    b = MujocoBackend(World.build(terrain=ROUGH), path_xy=path)
    m = b.model
    centre = m.geom_pos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "terrain")][:2]
    half = m.hfield_size[0][:2]
    grow = robot_reach(ROBOT) + MujocoParams().terrain_margin_m
    np.testing.assert_array_less(centre - half, path.min(0) - grow + 1e-9)
    np.testing.assert_array_less(path.max(0) + grow - 1e-9, centre + half)


def test_obstacles_are_solid_prisms_over_their_polygons() -> None:
    square = [[1.0, 1.0], [1.4, 1.0], [1.4, 1.4], [1.0, 1.4]]
    b = MujocoBackend(World.build(obstacles=[square]))
    geomid = np.zeros(1, np.int32)
    top = mujoco.mj_ray(b.model, b.data, np.array([1.2, 1.2, 3.0]), np.array([0, 0, -1.0]),
                        WORLD_GEOMS, 1, -1, geomid)
    assert mujoco.mj_id2name(b.model, mujoco.mjtObj.mjOBJ_GEOM, int(geomid[0])) == "obstacle_0"
    assert 3.0 - top == pytest.approx(MujocoParams().obstacle_height_m, abs=1e-6)
    side = mujoco.mj_ray(b.model, b.data, np.array([0.0, 1.2, 0.2]), np.array([1.0, 0, 0]),
                         WORLD_GEOMS, 1, -1, geomid)
    assert side == pytest.approx(1.0, abs=1e-6)


def test_tripod_stance_contacts_come_from_the_physics() -> None:
    b = MujocoBackend(World.build())
    frames = lift_tripod(b, 0, height=0.05, ticks=5)
    up = frames[4]  # tripod 1 at the top of its lift
    lifted = list(TRIPODS[0])
    assert not up.contact[lifted].any() and up.contact[list(TRIPODS[1])].all()
    assert up.extras["gait_state"] == "tripod1"
    # The supporting tripod carries the whole 56.94 kg (558.6 N), the centre leg the most.
    force = up.extras["contact_force"]
    assert force.sum() == pytest.approx(56.94 * 9.81, rel=0.03)
    ml = 2
    assert force[ml] == force[list(TRIPODS[1])].max()
    assert frames[-1].contact.all()


def test_touchdown_is_detected_where_the_ground_is_not_where_it_was_planned() -> None:
    """Rough ground: the foot descends until its contact closes (SPEC §2 phase 3); the
    recorded touchdown is on the true surface, whatever height the script expected."""
    w = World.build(terrain=ROUGH)
    b = MujocoBackend(w)
    b.read()
    target = b.read().truth.to_world(ROBOT.nominal_feet()[0] + [0.06, 0.0, 0.0])[:2]
    frame, _ = place_foot(b, 0, target, descend_step=0.005)
    assert frame.contact[0]
    (leg, x, y, z), = [t for t in frame.extras["touchdowns"] if t[0] == 0]
    assert abs(z - float(w.height(np.array([x, y])))) < 3e-3


@pytest.mark.parametrize("hold", [True, False], ids=["hold", "no_hold"])
def test_a_landing_tripod_stops_at_its_contacts_and_keeps_the_other_down(hold: bool) -> None:
    """SPEC §2 phase 3: a leg descends *until* its contact switch fires. A tripod lifted
    5.5 cm descends 1 cm per 0.1 s tick, so its feet meet the ground mid-tick. With the
    touchdown hold (default) the legs stop there (pressed 2 mm): the body rises < 2.5 mm and
    all six feet stay in contact. Without it the servos drive the feet on to the tick's
    target, up to 1 cm into the ground: the stiff legs jack the body up by > 4 mm and the
    other tripod comes off the ground (the cause of 2-foot ticks on rough ground)."""
    b = MujocoBackend(World.build(), params=MujocoParams(touchdown_hold=hold))
    legs = list(TRIPODS[0])
    feet = ROBOT.nominal_feet()
    for _ in range(6):
        feet[legs, 2] += 0.055 / 6
        frame = command_feet(b, feet)
    z_up = frame.truth.z
    for _ in range(8):
        if frame.contact[legs].all():
            break
        feet[[leg for leg in legs if not frame.contact[leg]], 2] -= 0.01
        frame = command_feet(b, feet)
    assert frame.contact[legs].all()
    rise = frame.truth.z - z_up
    if hold:
        assert rise < MujocoParams().touchdown_preload_m + 0.0005, rise
        assert frame.contact.all()
    else:
        assert rise > 0.004, rise
        assert not frame.contact[list(TRIPODS[1])].any()


def test_feet_land_within_1cm_of_the_planned_foothold_without_slip() -> None:
    b = MujocoBackend(World.build())
    rng = np.random.default_rng(11)
    for leg in range(6):
        nominal_w = b.read().truth.to_world(ROBOT.nominal_feet()[leg])[:2]
        target = nominal_w + rng.uniform(-0.05, 0.05, 2)
        frame, _ = place_foot(b, leg, target)
        assert frame.contact[leg]
        td = [t for t in frame.extras["touchdowns"] if t[0] == leg]
        assert td, f"no touchdown recorded for leg {leg}"
        assert np.hypot(td[0][1] - target[0], td[0][2] - target[1]) < 0.01
        # Let the load settle: the foot stays where it landed (no slip on dry ground).
        for _ in range(5):
            frame = command_feet(b, b.feet_body() * 0 + _feet_now(b))
        assert np.hypot(*(frame.truth_feet[leg, :2] - target)) < 0.01


def _feet_now(b: MujocoBackend) -> np.ndarray:
    q = b.read().joint_angles
    return ROBOT.forward_kinematics(q)


def test_foot_slip_moves_the_foot_by_what_the_slip_model_drew() -> None:
    slip = FootSlip(sigma_m=0.004, max_m=0.01)
    b = MujocoBackend(World.build(), effects=(slip,), seed=5)
    target = b.read().truth.to_world(ROBOT.nominal_feet()[2])[:2]
    frame, feet = place_foot(b, 2, target)
    slips = [s for s in frame.extras["foot_slips"] if s[1] == 2]
    assert len(slips) == 1
    _, _, dx, dy = slips[0]
    assert 0.0 < np.hypot(dx, dy) <= 0.01
    landed = np.array(frame.extras["touchdowns"][0][1:3])
    for _ in range(4):  # the foot is loaded: it stays where it slipped to
        frame = command_feet(b, feet)
    moved = frame.truth_feet[2, :2] - landed
    np.testing.assert_allclose(moved, [dx, dy], atol=1.5e-3)


def test_backlash_slides_the_body_sideways_at_each_tripod_lift_and_shows_in_roll() -> None:
    """Backlash(shift 3 mm, bias +1): every tripod lift slides the body 3 mm to its left
    (+y body); while that tripod is in transfer the body carries the roll
    roll_sign · slide / K_d = −0.003 / 1.37 = −2.19 mrad on top of what the stance itself
    does (measured without backlash in the same motion)."""
    bl = Backlash(shift_m=0.003, bias=1.0)
    runs = {}
    for name, eff in (("plain", ()), ("backlash", (bl,))):
        b = MujocoBackend(World.build(), effects=eff)
        ys, rolls, slides = [b.read().truth.y], [], []
        for tripod in (0, 1, 0, 1):
            frames = lift_tripod(b, tripod, ticks=5)
            rolls.append(frames[4].truth.roll)  # at the top of the lift
            ys.append(frames[-1].truth.y)
            slides += [s for f in frames for s in f.extras["backlash_slides"]]
        runs[name] = (np.diff(ys), np.array(rolls), slides)
    dy_plain, roll_plain, _ = runs["plain"]
    dy_bl, roll_bl, slides = runs["backlash"]
    assert [s for _, s in slides] == [0.003] * 4
    np.testing.assert_allclose(dy_bl - dy_plain, 0.003, atol=0.001)
    expected_roll = bl.roll_offset(0.003)
    assert expected_roll == pytest.approx(-0.003 / 1.37)
    np.testing.assert_allclose(roll_bl - roll_plain, expected_roll, atol=0.4e-3)
    assert np.abs(dy_plain).max() < 5e-4


def test_backlash_by_middle_leg_zigzags_with_the_supporting_middle_leg() -> None:
    bl = Backlash(shift_m=0.003, by_middle_leg=True)
    b = MujocoBackend(World.build(), effects=(bl,))
    signs = []
    for tripod in (0, 1, 0, 1):
        frames = lift_tripod(b, tripod, ticks=5)
        signs += [np.sign(s) for f in frames for _, s in f.extras["backlash_slides"]]
    # Tripod 1 lifted → tripod 2 supports on ML (left, +1); tripod 2 lifted → MR (right, −1).
    assert signs == [1.0, -1.0, 1.0, -1.0]


def test_leg_compliance_makes_the_softer_side_sag() -> None:
    soft_right = LegCompliance(stiffness_scale=(1.0, 0.5, 1.0, 0.5, 1.0, 0.5))
    b = MujocoBackend(World.build(), effects=(soft_right,))
    f = b.read()
    for _ in range(10):
        b.command(f.joint_angles)
        b.step(DT)
    # Right side (−y) lower: positive roll (right-hand rule about +x lifts +y).
    assert b.read().truth.roll > 1e-4


def test_same_seed_gives_a_bit_identical_trajectory() -> None:
    effects = (Backlash(shift_m=0.003, jitter_m=0.001, bias=0.0), FootSlip(sigma_m=0.002))

    def run(seed: int) -> np.ndarray:
        b = MujocoBackend(World.build(terrain=ROUGH), effects=effects, seed=seed)
        out = []
        for f in tripod_walk(b, 30):
            p = f.truth
            out.append([p.x, p.y, p.z, p.roll, p.pitch, p.yaw, *f.truth_feet.ravel()])
        return np.array(out)

    a, b, c = run(1), run(1), run(2)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_bad_input_is_rejected_with_a_named_error() -> None:
    b = MujocoBackend(World.build())
    with pytest.raises(ValueError, match="joint_targets"):
        b.command(np.zeros((6, 2)))
    with pytest.raises(ValueError, match="joint_targets"):
        b.command(np.full((6, 3), np.nan))
    with pytest.raises(ValueError, match="dt"):
        b.step(0.0)
    with pytest.raises(ValueError, match="friction"):
        MujocoBackend(World.build(), params=MujocoParams(friction=-1.0))
    with pytest.raises(ValueError, match="stiffness_scale"):
        MujocoBackend(World.build(), effects=(LegCompliance((1.0,) * 5),))
    with pytest.raises(ValueError, match="unsupported effect"):
        MujocoBackend(World.build(), effects=("backlash",))
    # Nothing was lost: the backend still runs.
    b.step(DT)
    assert b.read().contact.all()


@pytest.mark.parametrize(("friction", "slides"), [(0.2, True), (0.9, False)])
def test_feet_slip_down_a_slope_steeper_than_the_friction_angle(friction, slides) -> None:
    """15° slope: tan 15° = 0.27. Ground friction 0.2 < 0.27: the standing robot slides
    downhill; 0.9: it holds (SPEC §1 hemispherical rigid feet on wet clay vs dry soil)."""
    w = World.build(terrain=TerrainSpec("slope", slope_deg=15.0, direction_deg=0.0))
    b = MujocoBackend(w, params=MujocoParams(friction=friction))
    f0 = b.read()
    for _ in range(10):
        b.command(f0.joint_angles)
        b.step(DT)
    moved = f0.truth.x - b.read().truth.x  # downhill = −x (the slope rises towards east)
    if slides:
        assert moved > 0.05
    else:
        assert abs(moved) < 0.003
