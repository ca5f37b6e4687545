"""The generated SILO6 MJCF (sim.mjcf): loads clean, names, ranges, FK agreement with
robot_server.model, SPEC §1 masses, regeneration identical to the committed asset."""

import mujoco
import numpy as np
import pytest

from robot_server.model import LEG_NAMES, SILO6, TRIPODS
from sim import mjcf

ROBOT = SILO6()


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(mjcf.ASSET_DIR / mjcf.SCENE_FILE))


def _id(m: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(m, obj, name)
    assert i >= 0, f"{obj.name} {name!r} missing from the model"
    return i


def test_committed_asset_is_what_the_generator_writes() -> None:
    assert mjcf.stale_assets() == [], "run `python -m sim.mjcf` and commit the result"
    assert mjcf.main(["--check"]) == 0


def test_regenerating_into_a_fresh_directory_gives_identical_files(tmp_path) -> None:
    mjcf.write_assets(tmp_path)
    for f in (mjcf.ROBOT_FILE, mjcf.SCENE_FILE):
        assert (tmp_path / f).read_bytes() == (mjcf.ASSET_DIR / f).read_bytes()


def test_scene_steps_one_second_without_any_warning(model) -> None:
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, _id(model, mujoco.mjtObj.mjOBJ_KEY, "home"))
    mujoco.mj_step(model, d, nstep=int(round(1.0 / model.opt.timestep)))
    assert d.warning.number.sum() == 0, [
        (mujoco.mjtWarning(i).name, int(n)) for i, n in enumerate(d.warning.number) if n
    ]
    # Standing on the home keyframe: hip plane within 5 mm of H_m = standing_height.
    assert abs(d.qpos[2] - ROBOT.standing_height) < 0.005


def test_every_name_the_code_looks_up_exists(model) -> None:
    o = mujoco.mjtObj
    for leg in LEG_NAMES:
        _id(model, o.mjOBJ_GEOM, leg)
        _id(model, o.mjOBJ_SITE, leg)
        _id(model, o.mjOBJ_SENSOR, f"{leg}_touch")
        for j in mjcf.JOINTS:
            _id(model, o.mjOBJ_JOINT, f"{leg}_{j}_joint")
            _id(model, o.mjOBJ_ACTUATOR, f"{leg}_{j}")
            _id(model, o.mjOBJ_SENSOR, f"{leg}_{j}_pos")
    _id(model, o.mjOBJ_BODY, mjcf.ROOT_BODY)
    _id(model, o.mjOBJ_SITE, mjcf.IMU_SITE)
    _id(model, o.mjOBJ_SITE, mjcf.ARM_MOUNT_SITE)
    for s in ("imu_quat", "imu_gyro", "imu_acc", "imu_pos"):
        _id(model, o.mjOBJ_SENSOR, s)
    assert model.nu == 18 and model.njnt == 19  # 18 leg hinges + the free joint


def test_every_actuator_ctrlrange_fits_its_joint_range(model) -> None:
    for a in range(model.nu):
        j = model.actuator_trnid[a, 0]
        lo, hi = model.actuator_ctrlrange[a]
        jlo, jhi = model.jnt_range[j]
        assert model.actuator_ctrllimited[a] and model.jnt_limited[j]
        assert jlo <= lo < hi <= jhi, mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a)


def test_joint_ranges_are_the_model_py_limits(model) -> None:
    limits = (ROBOT.q1_limits, ROBOT.q2_limits, ROBOT.q3_limits)
    for leg in LEG_NAMES:
        for j, lim in zip(mjcf.JOINTS, limits, strict=True):
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{leg}_{j}_joint")
            np.testing.assert_allclose(model.jnt_range[jid], lim, atol=1e-12)


def test_masses_and_body_inertia_follow_spec_section_1(model) -> None:
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, mjcf.ROOT_BODY)
    # 44.34 + 6 × (1.0 + 0.5 + 0.6) = 56.94 kg
    assert model.body_subtreemass[root] == pytest.approx(56.94, abs=1e-9)
    assert model.body_mass[root] == pytest.approx(44.34, abs=1e-9)
    ixx, iyy, izz = model.body_inertia[root]
    # SPEC's Ixx, Iyy kept; Izz = m(a² + b²)/12 = 44.34 (0.88² + 0.45²)/12 = 3.610 (erratum).
    assert (ixx, iyy) == pytest.approx((0.99, 3.11), abs=1e-9)
    assert izz == pytest.approx(44.34 * (0.88**2 + 0.45**2) / 12, abs=1e-9)
    for leg in LEG_NAMES:
        for part, mass in (("coxa", 1.0), ("femur", 0.5), ("tibia", 0.6)):
            b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_{part}")
            assert model.body_mass[b] == pytest.approx(mass, abs=1e-12)


def test_spec_body_inertia_is_not_a_rigid_body_and_the_box_values_match() -> None:
    ixx, iyy, izz = ROBOT.body_inertia
    assert ixx + izz < iyy  # 0.99 + 0.99 < 3.11: violates the triangle inequality
    m, a, b, c = 44.34, 0.88, 0.45, 0.26
    assert m * (b**2 + c**2) / 12 == pytest.approx(ixx, abs=0.01)
    assert m * (a**2 + c**2) / 12 == pytest.approx(iyy, abs=0.01)
    fixed = mjcf.body_inertia(ROBOT)
    assert fixed[0] + fixed[2] >= fixed[1]


def test_foot_sites_match_forward_kinematics_for_random_angles(model) -> None:
    d = mujoco.MjData(model)
    rng = np.random.default_rng(20260611)
    lo = np.array([ROBOT.q1_limits[0], ROBOT.q2_limits[0], ROBOT.q3_limits[0]])
    hi = np.array([ROBOT.q1_limits[1], ROBOT.q2_limits[1], ROBOT.q3_limits[1]])
    sites = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n) for n in LEG_NAMES]
    qadr = [
        model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{n}_{j}_joint")]
        for n in LEG_NAMES
        for j in mjcf.JOINTS
    ]
    worst = 0.0
    for _ in range(200):
        q = rng.uniform(lo, hi, (6, 3))
        # A random body pose too: the test compares in the body frame.
        d.qpos[:3] = rng.uniform(-2, 2, 3)
        quat = rng.normal(size=4)
        d.qpos[3:7] = quat / np.linalg.norm(quat)
        d.qpos[qadr] = q.ravel()
        mujoco.mj_kinematics(model, d)
        r = d.xmat[1].reshape(3, 3)
        site_body = (d.site_xpos[sites] - d.xpos[1]) @ r
        fk = ROBOT.forward_kinematics(q)
        fk[:, 2] += ROBOT.foot_radius  # FK gives the foot point; the site is the sphere centre
        worst = max(worst, float(np.abs(site_body - fk).max()))
    assert worst < 1e-6


def test_home_keyframe_stands_at_standing_height_on_the_nominal_feet(model) -> None:
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, 0)
    assert d.qpos[2] == pytest.approx(ROBOT.standing_height)
    q = d.qpos[7:].reshape(6, 3)
    np.testing.assert_allclose(ROBOT.forward_kinematics(q), ROBOT.nominal_feet(), atol=1e-9)
    np.testing.assert_allclose(d.ctrl, d.qpos[7:], atol=1e-12)


def test_femur_servo_is_the_strongest_and_one_tripod_carries_the_robot(model) -> None:
    """Joint 2 (femur) carries the largest torques (thesis Fig. B.8). Standing on one tripod
    (the other lifted 5 cm) the static torques stay under the limits with margin and the
    femur's is the largest; the body holds its height within 1 cm."""
    p = mjcf.ModelParams()
    assert p.femur.torque_limit > max(p.coxa.torque_limit, p.tibia.torque_limit)
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, 0)
    feet = ROBOT.nominal_feet()
    feet[list(TRIPODS[0]), 2] += 0.05
    q, ok = ROBOT.inverse_kinematics(feet)
    assert ok.all()
    d.ctrl[:] = q.ravel()
    mujoco.mj_step(model, d, nstep=1000)  # 2 s
    tau = np.abs(d.actuator_force).reshape(6, 3)
    support = list(TRIPODS[1])
    assert tau[support, 1].max() > tau[support, 0].max()
    assert tau[support, 1].max() > tau[support, 2].max()
    assert tau[support, 1].max() < 0.7 * p.femur.torque_limit
    assert tau[support, 2].max() < 0.7 * p.tibia.torque_limit
    assert abs(d.qpos[2] - ROBOT.standing_height) < 0.01


def test_bad_model_parameters_are_rejected_by_name() -> None:
    with pytest.raises(ValueError, match="timestep"):
        mjcf.ModelParams(timestep=0.0).validate()
    with pytest.raises(ValueError, match="foot_solref"):
        mjcf.ModelParams(foot_solref=(0.001, 1.0)).validate()
    bad = mjcf.ServoParams(kp=-1, kv=1, torque_limit=1, armature=0, damping=0, frictionloss=0)
    with pytest.raises(ValueError, match="femur.kp"):
        mjcf.ModelParams(femur=bad).validate()
