"""Kinematic backend physics: fixed support feet, exact pose fit, touchdown on the terrain,
the effects' sign and size (SPEC §3 dr2, eq. 6.8)."""

import numpy as np
import pytest

from robot_server.model import SILO6, TRIPODS
from robot_server.port import BodyPose, HardwarePort
from sim.effects import Backlash, FootSlip, effect_from_dict
from sim.kinematic_backend import KinematicBackend, fit_rigid
from sim.world import TerrainSpec, World

ROBOT = SILO6()
DT = 0.1


def command_feet(kb: KinematicBackend, feet_body: np.ndarray) -> None:
    q, ok = ROBOT.inverse_kinematics(feet_body)
    assert ok.all(), "scripted foot target out of reach"
    kb.command(q)
    kb.step(DT)


def scripted_walk(kb: KinematicBackend, ticks: int, v: float = 0.05):
    """A plain alternating-tripod walk driven in the body frame (not the free gait): the
    lifted tripod rises 1 cm/tick for 4 ticks, moves to 4 cm ahead of its nominal foothold,
    then descends 1 cm/tick until its contacts close; feet in contact move back at v.
    Yields (frame_before, frame_after) per tick."""
    fb = kb.feet_body()
    nominal = ROBOT.nominal_feet()
    swing, k_phase = 0, 0
    before = kb.read()
    for _ in range(ticks):
        legs = list(TRIPODS[swing])
        target = fb.copy()
        target[before.contact, 0] -= v * DT
        if k_phase < 4:
            target[legs, 2] += 0.01
        elif k_phase < 8:
            goal = nominal[legs, :2] + [0.04, 0.0]
            target[legs, :2] += (goal - fb[legs, :2]) / (8 - k_phase)
        else:
            air = [i for i in legs if not before.contact[i]]
            target[air, 2] -= 0.01
        command_feet(kb, target)
        fb = target
        after = kb.read()
        yield before, after
        k_phase += 1
        if k_phase > 8 and after.contact[legs].all():
            swing, k_phase = 1 - swing, 0
        before = after


def test_backend_is_a_hardware_port() -> None:
    assert isinstance(KinematicBackend(World.build()), HardwarePort)


@pytest.mark.parametrize(
    "terrain",
    [TerrainSpec("flat"), TerrainSpec("slope", slope_deg=5, direction_deg=30),
     TerrainSpec("rough", amplitude_m=0.02, wavelength_m=1.5, seed=3)],
    ids=["flat", "slope", "rough"],
)
def test_standing_start_feet_on_ground_body_level(terrain: TerrainSpec) -> None:
    w = World.build(terrain)
    kb = KinematicBackend(w, ROBOT, BodyPose(1.0, 2.0, yaw=0.4))
    f = kb.read()
    np.testing.assert_allclose(f.truth_feet[:, 2], w.height(f.truth_feet), atol=1e-12)
    assert f.contact.all()
    assert (f.truth.roll, f.truth.pitch, f.truth.yaw) == pytest.approx((0, 0, 0.4), abs=1e-12)
    assert f.truth.z - f.truth_feet[:, 2].mean() == pytest.approx(ROBOT.standing_height)
    # Footprint = the nominal feet (work-volume centres) under the body.
    np.testing.assert_allclose(f.truth.to_body(f.truth_feet)[:, :2],
                               ROBOT.nominal_feet()[:, :2], atol=1e-12)


@pytest.mark.parametrize(
    "terrain",
    [TerrainSpec("flat"), TerrainSpec("slope", slope_deg=5, direction_deg=120),
     TerrainSpec("rough", amplitude_m=0.02, wavelength_m=1.5, seed=3)],
    ids=["flat", "slope", "rough"],
)
def test_support_feet_fixed_and_touchdown_on_the_terrain(terrain: TerrainSpec) -> None:
    w = World.build(terrain)
    kb = KinematicBackend(w, ROBOT, BodyPose(0.0, 0.0, yaw=0.2))
    touchdowns = 0
    for before, after in scripted_walk(kb, 150):
        held = before.contact & after.contact
        # A foot that stays in contact does not move in the world, at all.
        assert np.array_equal(before.truth_feet[held], after.truth_feet[held])
        for leg, x, y, z in after.extras["touchdowns"]:
            touchdowns += 1
            assert z == pytest.approx(float(w.height(np.array([x, y]))), abs=1e-12)
            # It was in the air above the ground just before.
            assert before.truth_feet[leg, 2] > w.height(before.truth_feet[leg])
        air = ~after.contact
        assert np.all(after.truth_feet[air, 2] > w.height(after.truth_feet[air]))
    assert touchdowns >= 15  # 150 ticks of 13–14-tick tripod transfers
    # The body advanced: about v·t = 0.05 × 15 s = 0.75 m along its heading (0.2 rad).
    p = kb.truth_pose()
    assert np.hypot(p.x, p.y) == pytest.approx(0.75, rel=0.02)
    assert np.arctan2(p.y, p.x) == pytest.approx(0.2, abs=1e-3)


def test_pose_fit_exact_on_flat_ground() -> None:
    kb = KinematicBackend(World.build(), ROBOT, BodyPose(0.5, -0.3, yaw=-0.7))
    for _, after in scripted_walk(kb, 60):
        c = after.contact
        assert c.sum() >= 3
        fk = ROBOT.forward_kinematics(after.joint_angles)
        # Commanded FK of every supporting foot lands on its world point (residual 0).
        np.testing.assert_allclose(after.truth.to_world(fk[c]), after.truth_feet[c], atol=1e-9)
        assert after.truth.z == pytest.approx(ROBOT.standing_height, abs=1e-9)
        assert (after.truth.roll, after.truth.pitch) == pytest.approx((0, 0), abs=1e-9)
        assert after.truth.yaw == pytest.approx(-0.7, abs=1e-9)
    # Commanded body motion: 0.05 m/s × 6 s = 0.30 m along the heading.
    p = kb.truth_pose()
    assert np.hypot(p.x - 0.5, p.y + 0.3) == pytest.approx(0.30, abs=1e-9)


def test_fit_rigid_recovers_a_known_transform() -> None:
    rng = np.random.default_rng(4)
    a = rng.normal(size=(3, 3))
    r = BodyPose(0, 0, 0, 0.1, -0.2, 2.5).rotation()
    p = np.array([1.0, -2.0, 0.3])
    r_fit, p_fit = fit_rigid(a, a @ r.T + p)
    np.testing.assert_allclose(r_fit, r, atol=1e-12)
    np.testing.assert_allclose(p_fit, p, atol=1e-12)


def test_backlash_slides_body_sideways_with_matching_roll() -> None:
    bl = Backlash(shift_m=0.003, bias=1.0)
    kb = KinematicBackend(World.build(), ROBOT, BodyPose(0.0, 0.0, yaw=np.pi / 2),
                          effects=[bl])
    ref = KinematicBackend(World.build(), ROBOT, BodyPose(0.0, 0.0, yaw=np.pi / 2))
    lifts = 0
    for (_, a), (_, b) in zip(scripted_walk(kb, 100, v=0.0), scripted_walk(ref, 100, v=0.0),
                              strict=True):
        slides = a.extras["backlash_slides"]
        lifts += len(slides)
        assert all(d == 0.003 for _, d in slides)
        if a.extras["gait_state"] == "support":
            assert a.truth.roll == pytest.approx(0.0, abs=1e-12)
        else:
            # Roll offset = roll_sign · d / K_d = −0.003 / 1.37 rad (eq. 6.8 inverted).
            assert a.truth.roll == pytest.approx(-0.003 / 1.37, abs=1e-12)
        assert b.truth.roll == pytest.approx(0.0, abs=1e-12)
    assert lifts >= 6
    # Heading north: body left (+y body) = west (−x world); 3 mm per tripod lift.
    p, q = kb.truth_pose(), ref.truth_pose()
    assert p.x - q.x == pytest.approx(-0.003 * lifts, abs=1e-9)
    assert p.y - q.y == pytest.approx(0.0, abs=1e-9)


def test_backlash_turn_accumulates_per_lift() -> None:
    bl = Backlash(shift_m=0.002, bias=1.0, yaw_rad=0.001)
    kb = KinematicBackend(World.build(), ROBOT, effects=[bl])
    lifts = sum(len(a.extras["backlash_slides"]) for _, a in scripted_walk(kb, 100, v=0.0))
    # Each lift slides 2 mm left and turns 0.001 rad counter-clockwise; the encoders see none.
    assert lifts >= 6
    assert kb.truth_pose().yaw == pytest.approx(0.001 * lifts, abs=1e-9)


def test_foot_slip_moves_touchdowns_within_its_bound() -> None:
    slip = FootSlip(sigma_m=0.002, max_m=0.004)
    runs, ends = [], []
    for effects in ([slip], [slip], []):
        kb = KinematicBackend(World.build(), ROBOT, effects=effects, seed=11)
        tds = [td for _, a in scripted_walk(kb, 120) for td in a.extras["touchdowns"]]
        runs.append(np.array(tds))
        ends.append(kb.truth_pose())
    slipped, again, clean = runs
    assert np.array_equal(slipped, again) and ends[0] == ends[1]  # same seed, same slips
    # The first tripod lands while the body still stands on unslipped feet: each of its
    # touchdowns is off by exactly one slip, 0 < |slip| <= max_m.
    d = np.hypot(*(slipped[:3, 1:3] - clean[:3, 1:3]).T)
    assert np.all((d > 0) & (d <= 0.004 + 1e-12))
    np.testing.assert_array_equal(slipped[:, 3], 0.0)  # still on the (flat) ground
    # Later the slipped feet carry the body: it drifts off the clean run (odometry error).
    assert np.hypot(ends[0].x - ends[2].x, ends[0].y - ends[2].y) > 1e-4


@pytest.mark.parametrize(
    ("entry", "name"),
    [({"type": "wobble"}, "effects.type"),
     ({"type": "backlash", "shift": 1}, "shift"),
     ({"type": "backlash", "shift_m": 0.5}, "backlash.shift_m"),
     ({"type": "foot_slip", "sigma_m": "big"}, "sigma_m")],
)
def test_effect_entries_are_validated(entry: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        effect_from_dict(entry)


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_the_true_head_follows_the_body_through_the_period(backend: str) -> None:
    # The robot places every sample of a period with its pose at the period's start; the
    # world must not: the body walks on while the arm sweeps (the judge of "no foot on
    # unswept ground" and the detector's readings both use where the head truly was).
    from sim.run import prepare
    from sim.scenario import parse_scenario
    sc = {"seed": 1, "backend": backend, "duration_s": 60, "localization": "truth",
          "start": {"x": 0.5, "y": 0.5, "yaw_deg": 30.0}, "sensors": {"detector": {}},
          "speed_mps": 0.05, "mission": {"type": "open_loop", "crab_deg": 0.0}}
    run = prepare(parse_scenario(sc))
    prev = run.loop.step().frame
    moved, checked = 0.0, 0
    for _ in range(400):
        rec = run.loop.step()
        f = rec.frame
        tr, ds = f.extras.get("head_truth_xy"), f.extras.get("detector")
        if tr is not None and ds is not None and len(ds.t) > 1:
            w0 = prev.truth.to_world(ds.head_body)[:, :2]
            w1 = f.truth.to_world(ds.head_body)[:, :2]
            frac = np.clip((np.asarray(ds.t) - prev.t) / (f.t - prev.t), 0.0, 1.0)[:, None]
            assert np.allclose(tr, (1 - frac) * w0 + frac * w1, atol=1e-9)
            moved = max(moved, float(np.abs(w1 - w0).max()))
            checked += 1
        prev = f
    assert checked > 50 and moved > 1e-3  # the body did move within periods
