"""Dynamics: MJX coefficients against MuJoCo C and pinocchio, the bundled Panda against example-robot-data,
torque and torque-rate limits recomputed independently with MuJoCo C, infeasibility and model limits."""

import importlib.resources

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import jtotp
from jtotp.examples import example_paths
from reference import erd_urdf, mujoco_coefficients, mujoco_from_urdf, signed_ratio, torque_rows

PANDA_ARM = [f"panda_joint{i}" for i in range(1, 8)]
BUNDLED = str(importlib.resources.files("jtotp").joinpath("data/panda.xml"))


def random_states(dof, rng, shape=(3, 11)):
    return (rng.uniform(-1.5, 1.5, shape + (dof,)), rng.uniform(-2, 2, shape + (dof,)),
            rng.uniform(-3, 3, shape + (dof,)))


def rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


@pytest.mark.parametrize("urdf,joints", [("panda.urdf", PANDA_ARM), ("ur5_robot.urdf", None), ("xarm7.urdf", None)])
def test_coefficients_match_mujoco_c_and_pinocchio(urdf, joints):
    path = erd_urdf(urdf)
    robot = jtotp.Robot.from_file(path, joints=joints)
    rng = np.random.default_rng(0)
    q, dq, ddq = random_states(robot.dof, rng)
    m, c, g = robot.coefficients(q, dq, ddq)  # one vmapped, jitted MJX call for the (3, 11) batch
    ref = mujoco_from_urdf(path)
    pmodel = pin.buildModelFromUrdf(path)
    pdata = pmodel.createData()
    pin_idx = [pmodel.joints[pmodel.getJointId(n)].idx_q for n in robot.joint_names]
    for b, k in np.ndindex(q.shape[:2]):
        qpos = ref.qpos0.copy()
        qpos[robot.qpos_index] = q[b, k]
        mc = mujoco_coefficients(ref, qpos, dq[b, k], ddq[b, k], robot.dof_index)
        pq, pv, pa = (np.zeros(pmodel.nv) for _ in range(3))
        pq = pin.neutral(pmodel)
        pq[pin_idx] = q[b, k]
        pv[pin_idx], pa[pin_idx] = dq[b, k], ddq[b, k]
        pg = pin.rnea(pmodel, pdata, pq, np.zeros(pmodel.nv), np.zeros(pmodel.nv)).copy()
        pm = pin.rnea(pmodel, pdata, pq, np.zeros(pmodel.nv), pv).copy() - pg
        pc = pin.rnea(pmodel, pdata, pq, pv, pa).copy() - pg
        for ours, c_ref, p_ref in zip((m[b, k], c[b, k], g[b, k]), mc, (pm[pin_idx], pc[pin_idx], pg[pin_idx])):
            assert rel(ours, c_ref) <= 1e-9
            assert rel(ours, p_ref) <= 1e-9


def test_armature_enters_the_solver_rows_and_the_gradient_alike(tmp_path):
    """Rotor inertia (MJCF `armature`) is part of M: the solver's coefficients and the gradient's traced ones equal
    MuJoCo C's mj_inverse (which adds it; mj_rne does not), to 1e-9."""
    import jax.numpy as jnp

    text = open(BUNDLED).read()
    for j, a in ((1, 0.3), (4, 0.2), (7, 0.05)):
        text = text.replace(f'<joint name="joint{j}"', f'<joint armature="{a}" name="joint{j}"')
    path = tmp_path / "panda_armature.xml"
    path.write_text(text)
    robot = jtotp.Robot.from_file(str(path))
    model = mujoco.MjModel.from_xml_path(str(path))
    assert np.count_nonzero(model.dof_armature) == 3
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT  # random states leave the joint ranges
    q, dq, ddq = random_states(7, np.random.default_rng(3), (2, 5))
    ours = robot.coefficients(q, dq, ddq)
    traced = [np.asarray(v) for v in robot.inverse_coefficients(jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq))]
    data = mujoco.MjData(model)

    def inverse(qpos, qvel, qacc):
        data.qpos[:], data.qvel[:], data.qacc[:] = qpos, qvel, qacc
        mujoco.mj_inverse(model, data)
        return data.qfrc_inverse.copy()

    zero = np.zeros(7)
    for b, k in np.ndindex(q.shape[:2]):
        g = inverse(q[b, k], zero, zero)
        ref = (inverse(q[b, k], zero, dq[b, k]) - g, inverse(q[b, k], dq[b, k], ddq[b, k]) - g, g)
        for name, r, a, t in zip("mcg", ref, ours, traced):
            assert rel(a[b, k], r) <= 1e-9, name
            assert rel(t[b, k], r) <= 1e-9, name
        without = mujoco_coefficients(model, q[b, k], dq[b, k], ddq[b, k], robot.dof_index)[0]
        assert rel(without, ref[0]) > 1e-3  # the armature matters here: a check that leaves it out fails


def test_bundled_panda_agrees_with_example_robot_data():
    ours, theirs = jtotp.Robot.default(), jtotp.Robot.from_file(erd_urdf("panda.urdf"), joints=PANDA_ARM)
    assert ours.dof == 7 and ours.joint_names == tuple(f"joint{i}" for i in range(1, 8))
    np.testing.assert_allclose(ours.position_lower, theirs.position_lower)
    np.testing.assert_allclose(ours.position_upper, theirs.position_upper)
    np.testing.assert_allclose(ours.limits.torque, theirs.limits.torque[1])  # URDF effort
    q, dq, ddq = random_states(7, np.random.default_rng(1))
    for a, b in zip(ours.coefficients(q, dq, ddq), theirs.coefficients(q, dq, ddq)):
        assert rel(a, b) <= 1e-9


def test_bundled_robot_carries_its_data_sheet():
    robot = jtotp.Robot.default()
    np.testing.assert_allclose(robot.limits.velocity, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_allclose(robot.limits.acceleration, [15, 7.5, 10, 12.5, 15, 20, 20])
    np.testing.assert_allclose(robot.limits.jerk, [7500, 3750, 5000, 6250, 7500, 10000, 10000])
    np.testing.assert_allclose(robot.limits.torque, [87] * 4 + [12] * 3)
    np.testing.assert_allclose(robot.limits.torque_rate, [1000] * 7)


@pytest.fixture(scope="module")
def panda():
    robot = jtotp.Robot.default()
    return robot, mujoco.MjModel.from_xml_path(BUNDLED), example_paths()[:6]


def torque_check(panda, res, wps, torque, rate=None):
    """Worst torque / limit and torque-rate / limit (steps and ramps, signed) over the paths, from MuJoCo C."""
    robot, ref, _ = panda
    worst, worst_rate = 0.0, 0.0
    for b in range(len(wps)):
        r = torque_rows(ref, wps[b], res.s, res.x[b], robot.qpos_index, robot.dof_index)
        np.testing.assert_allclose(res.tau[b], r["tau"], atol=1e-9 * np.abs(r["tau"]).max())
        worst = max(worst, np.max(signed_ratio(r["tau"], torque)))
        if rate is not None:
            worst_rate = max(worst_rate, np.max(signed_ratio(r["rate"], rate)), np.max(signed_ratio(r["ramps"], rate)))
    return worst, worst_rate


def test_torque_limits_hold_and_bind(panda):
    robot, _, wps = panda
    torque = 0.5 * np.asarray(robot.limits.torque)
    res = jtotp.retime(wps, robot.limits.replace(torque=torque, torque_rate=None), robot=robot)
    assert np.all(res.ok), res.message
    worst, _ = torque_check(panda, res, wps, torque)
    assert worst <= 1 + 1e-9
    assert worst >= 1 - 1e-6  # the torque limit is active somewhere


def test_torque_rate_limits_hold_and_cost_time(panda):
    robot, _, wps = panda
    torque = 0.5 * np.asarray(robot.limits.torque)
    durations = []
    for rate in (1000.0, 300.0, 100.0):
        res = jtotp.retime(wps, robot.limits.replace(torque=torque, torque_rate=rate), robot=robot)
        assert np.all(res.ok), res.message
        worst, worst_rate = torque_check(panda, res, wps, torque, rate)
        assert worst <= 1 + 1e-9 and worst_rate <= 1 + 1e-9
        durations.append(res.duration)
    assert worst_rate >= 1 - 1e-6
    d = np.stack(durations)
    assert np.all(np.diff(d, axis=0) >= -1e-9 * d[1:]) and np.all(d[-1] > d[0])


def test_gravity_beyond_the_limit_is_infeasible_and_isolated(panda):
    robot, _, _ = panda
    upright = np.array([0.0, 0.0, 0.0, -0.1, 0.0, 0.1, 0.0])
    stretched = np.array([0.0, 1.5, 0.0, -0.1, 0.0, 1.6, 0.0])
    turn = np.array([0.3, 0.0, 0.3, 0.0, 0.3, 0.0, 0.3])  # joints whose motion barely loads joint 2
    good = np.stack([upright, upright + turn, upright + 2 * turn])
    bad = np.stack([upright, 0.5 * (upright + stretched), stretched])
    torque = np.array([87.0, 20.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # holds about 6 Nm upright, not 40+ stretched
    lim = robot.limits.replace(torque=torque, torque_rate=None)
    res = jtotp.retime(np.stack([good, bad, good[::-1]]), lim, robot=robot)
    assert res.status[1] == jtotp.Status.INFEASIBLE
    assert "joint2" in res.message[1] and "node 100 (s = 1)" in res.message[1] and "torque limit" in res.message[1]
    assert res.status[0] == jtotp.Status.OK and res.status[2] == jtotp.Status.OK
    alone = jtotp.retime(good, lim, robot=robot)
    np.testing.assert_array_equal(alone.x, res.x[0])


MJCF = """<mujoco><worldbody><body><inertial pos="0 0 0.1" mass="1" diaginertia="0.01 0.01 0.01"/>
  <joint name="a" axis="0 1 0" actuatorfrcrange="-5 5"/>
  <body pos="0 0 0.2"><inertial pos="0 0 0.1" mass="1" diaginertia="0.01 0.01 0.01"/><joint name="b" axis="0 1 0"/>
  <body pos="0 0 0.2"><inertial pos="0 0 0.1" mass="1" diaginertia="0.01 0.01 0.01"/><joint name="c" axis="0 1 0"/>
  <body pos="0 0 0.2"><inertial pos="0 0 0.1" mass="1" diaginertia="0.01 0.01 0.01"/><joint name="d" axis="0 1 0"/>
  <body pos="0 0 0.2"><inertial pos="0 0 0.1" mass="1" diaginertia="0.01 0.01 0.01"/><joint name="e" axis="0 1 0"/>
  </body></body></body></body></body></worldbody>
  <actuator><motor joint="b" ctrlrange="-2 2" gear="10"/><general joint="c" forcerange="-7 7" forcelimited="true"/>
  <position joint="d" ctrlrange="-1 1" kp="100"/></actuator></mujoco>"""


def test_torque_limits_from_the_model(tmp_path):
    f = tmp_path / "arm.xml"
    f.write_text(MJCF)
    robot = jtotp.Robot.from_file(f)
    lo, hi = robot.limits.torque
    np.testing.assert_allclose(hi, [5, 20, 7, np.inf, np.inf])
    np.testing.assert_allclose(lo, [-5, -20, -7, -np.inf, -np.inf])
    assert robot.torque_source == ("joint actuatorfrcrange", "motor ctrlrange x gear", "actuator forcerange",
                                   "none", "none")
    res = jtotp.retime(np.array([[0.0] * 5, [0.05] * 5]), jtotp.Limits(velocity=1.0, acceleration=5.0), robot=robot)
    assert res.ok and res.tau.shape == (101, 5)


def test_locked_joints_and_wrong_dof():
    robot = jtotp.Robot.from_file(erd_urdf("panda.urdf"), joints=PANDA_ARM, locked={"panda_finger_joint1": 0.02})
    assert robot.dof == 7 and robot.qpos_template[robot.mj_model.joint("panda_finger_joint1").qposadr[0]] == 0.02
    with pytest.raises(ValueError, match="7 joints"):
        jtotp.retime(np.zeros((3, 6)), robot.limits, robot=robot)


def test_robots_of_one_model_share_their_compiled_dynamics():
    """A model loaded again compiles nothing again (its MJX functions are shared); a robot whose locked joints
    sit elsewhere is another model, with its own torques."""
    a, b = jtotp.Robot.default(), jtotp.Robot.default()
    assert a is not b and a.key == b.key and a._coefficients is b._coefficients
    arm = lambda p: jtotp.Robot.from_file(erd_urdf("panda.urdf"), joints=PANDA_ARM, locked={"panda_finger_joint1": p})
    shut, open_ = arm(0.0), arm(0.04)
    assert len({a.key, shut.key, open_.key}) == 3 and shut._coefficients is not open_._coefficients
    q, dq, ddq = random_states(7, np.random.default_rng(2))
    assert rel(shut.coefficients(q, dq, ddq)[2], open_.coefficients(q, dq, ddq)[2]) > 1e-6  # the fingers weigh


@pytest.mark.parametrize("content,words", [(None, "not found"), ("not xml at all", "cannot load"),
                                           ("<robot name='x'><link name='a'/></robot>", "no joints"),
                                           ("<mujoco><worldbody><body><freejoint/><geom size='0.1'/></body>"
                                            "</worldbody></mujoco>", "free/ball")])
def test_bad_model_files(tmp_path, content, words):
    f = tmp_path / ("m.urdf" if content and content.startswith("<robot") else "m.xml")
    if content is not None:
        f.write_text(content)
    with pytest.raises(jtotp.RobotModelError, match=words):
        jtotp.Robot.from_file(f)
