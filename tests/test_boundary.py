"""Start and end states other than rest (retime's start_velocity / end_velocity): a one-joint line against
Ruckig's time-optimal motion from the same state (second order, and with a jerk limit from zero acceleration), a
path split in two and rejoined at the split's speed, the limits recomputed from scipy's spline, from the 1 kHz
samples' finite differences and MuJoCo C, and the errors at the boundary; given start and end accelerations
against Ruckig's motion between the same states. Each against its reference, most with both backends (HiGHS and the
interior-point method), and batches of paths at rest, moving and accelerating in one IPM call."""

import importlib.resources

import mujoco
import numpy as np
import pytest
import ruckig

import jtotp
from jtotp.examples import example_paths
from jtotp.ipm import NO_START
from reference import joint_torques, spline_derivatives, steps, worst_ratios

V, A, J, L = 2.0, 10.0, 100.0, 2.0
LIMITS = jtotp.Limits(velocity=V, acceleration=A)
LINE = np.array([[0.0], [L]])


def ruckig_duration(v0, v1, jerk=np.inf):
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [L]
    inp.current_velocity, inp.target_velocity = [v0], [v1]  # and zero acceleration at both
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [V], [A], [jerk]  # inf: second order
    traj = ruckig.Trajectory(1)
    assert ruckig.Ruckig(1).calculate(inp, traj) == ruckig.Result.Working
    return traj.duration


BACKENDS = pytest.mark.parametrize("backend", ["highs", "ipm"])


@BACKENDS
@pytest.mark.parametrize("v0,v1", [(1.0, 0.0), (2.0, 0.0), (0.0, 1.5), (1.0, 1.5)])
def test_line_from_a_moving_state_matches_ruckig(v0, v1, backend):
    res = jtotp.retime(LINE, LIMITS, n_grid=400, start_velocity=[v0], end_velocity=[v1], backend=backend)
    assert res.ok, res.message
    t_ref = ruckig_duration(v0, v1)
    assert abs(float(res.duration) / t_ref - 1) <= 0.005, (float(res.duration), t_ref)
    np.testing.assert_allclose([res.qd[0, 0], res.qd[-1, 0]], [v0, v1], rtol=1e-12)
    ratios, _ = worst_ratios(LINE, res.s, res.x, v=V, a=A)
    assert max(ratios.values()) <= 1 + 1e-9
    traj = res.sample(1000.0)  # the time law starts and ends at the given speeds (at rest: to rounding)
    np.testing.assert_allclose([traj.qd[0, 0], traj.qd[-1, 0]], [v0, v1], rtol=1e-2, atol=1e-12)


@BACKENDS
@pytest.mark.parametrize("v0,v1", [(0.5, 0.0), (2.0, 0.0), (0.0, 1.0), (1.0, 1.0), (1.9, 0.3)])
def test_jerk_limited_line_from_a_moving_state_matches_ruckig(v0, v1, backend):
    lim = LIMITS.replace(jerk=J)
    res = jtotp.retime(LINE, lim, n_grid=400, start_velocity=[v0], end_velocity=[v1], backend=backend)
    assert res.ok, res.message
    t_ref = ruckig_duration(v0, v1, J)
    assert abs(float(res.duration) / t_ref - 1) <= 0.005, (float(res.duration), t_ref)
    assert float(res.duration) < ruckig_duration(0.0, 0.0, J) or v0 == v1 == 0  # a running start saves time
    np.testing.assert_allclose([res.qd[0, 0], res.qd[-1, 0]], [v0, v1], rtol=1e-12)
    ratios, _ = worst_ratios(LINE, res.s, res.x, v=V, a=A, j=J)  # the ramps from and to the moving states too
    assert max(ratios.values()) <= 1 + 1e-9, ratios


@pytest.mark.parametrize("v0,v1,a0,backend", [(0.5, 0.0, None, "highs"), (1.9, 0.3, None, "highs"),
                                              (1.9, 0.3, None, "ipm"), (0.5, 0.0, -5.0, "highs")])
def test_jerk_limited_moving_start_samples_within_the_limits(v0, v1, a0, backend):
    res = jtotp.retime(LINE, LIMITS.replace(jerk=J), n_grid=200, start_velocity=[v0], end_velocity=[v1],
                       dense_check=1000.0, start_acceleration=None if a0 is None else [a0], backend=backend)
    assert res.ok, res.message
    traj = res.sample(1000.0)
    t, q = traj.t[:-1], traj.q[:-1, 0]  # uniform steps (the last sample is at t = T exactly)
    dt = t[1] - t[0]
    qd, qdd, jerk = (np.diff(q, n) / dt**n for n in (1, 2, 3))
    np.testing.assert_allclose([traj.qd[0, 0], traj.qd[-1, 0]], [v0, v1], rtol=2e-3, atol=1e-12)
    for value, limit in ((qd, V), (qdd, A), (jerk, J)):
        assert np.max(np.abs(value)) <= 1.001 * limit, (np.max(np.abs(value)), limit)
    assert np.max(np.abs(jerk[:20])) > 0.5 * J  # the jerk limit shapes the start


def test_jerk_limited_line_split_at_its_cruise_speed():  # HiGHS (the IPM: the Ruckig and torque tests)
    lim = LIMITS.replace(jerk=J)
    whole = jtotp.retime(LINE, lim, n_grid=400)
    half = np.array([[0.0], [L / 2]])
    first = jtotp.retime(half, lim, n_grid=200, end_velocity=[V])  # it cruises at V in its middle
    second = jtotp.retime(half, lim, n_grid=200, start_velocity=[V])
    assert whole.ok and first.ok and second.ok, (first.message, second.message)
    total = float(first.duration) + float(second.duration)
    assert abs(total / float(whole.duration) - 1) <= 0.005, (total, float(whole.duration))


@BACKENDS
def test_split_path_rejoined_at_the_split_speed(backend):
    w = np.random.default_rng(3).uniform(-1, 1, (6, 3))
    s = np.linspace(0.0, 1.0, 401)
    q, dq, ddq = spline_derivatives(w, s)
    lim = jtotp.Limits(velocity=[1.0, 1.5, 2.0], acceleration=(-4.0, 6.0))
    whole = jtotp.retime(jtotp.SampledPath(s, q, dq, ddq), lim, backend=backend)
    assert whole.ok, whole.message
    k = 200
    qd_split = dq[k] * np.sqrt(whole.x[k])
    halves = []
    for part, ends in ((slice(0, k + 1), dict(end_velocity=qd_split)), (slice(k, None), dict(start_velocity=qd_split))):
        # the same geometry, each half parametrised over [0, 1]: q'(sigma) = q'(s) / 2, q'' / 4
        half = jtotp.SampledPath(2 * (s[part] - s[part][0]), q[part], dq[part] / 2, ddq[part] / 4)
        res = jtotp.retime(half, lim, backend=backend, **ends)
        assert res.ok, res.message
        halves.append(float(res.duration))
    total = sum(halves)
    assert total >= float(whole.duration) * (1 - 1e-9)  # no faster than the whole
    assert total <= float(whole.duration) * 1.01, (total, float(whole.duration))


@pytest.mark.parametrize("third,sddot,backend", [(False, None, "highs"), (True, None, "highs"),
                                                (True, 1.0, "highs"), (True, None, "ipm")],
                         ids=["second-order", "jerk-and-torque-rate", "jerk-and-torque-rate-accelerating",
                              "jerk-and-torque-rate-ipm"])
def test_torque_limits_from_a_moving_start(third, sddot, backend):
    robot = jtotp.Robot.default()
    model = mujoco.MjModel.from_xml_path(str(importlib.resources.files("jtotp").joinpath("data/panda.xml")))
    w = example_paths()[0]
    lim = robot.limits.replace(torque=0.3 * np.asarray(robot.limits.torque))
    lim = lim if third else lim.replace(jerk=None, torque_rate=None)
    s = np.linspace(0.0, 1.0, 101)
    _, dq, ddq = spline_derivatives(w, s)  # scipy's tangent: parallel to jtotp's to rounding
    rest = jtotp.retime(w, lim, robot=robot, backend=backend)
    # a given start acceleration: q'' sdot^2 + q' sddot at sdot = 0.5
    a0 = None if sddot is None else ddq[0] * 0.25 + dq[0] * sddot
    res = jtotp.retime(w, lim, robot=robot, start_velocity=dq[0] * 0.5, start_acceleration=a0, backend=backend)
    assert rest.ok and res.ok, res.message
    assert res.duration < rest.duration  # a running start saves time
    tau = joint_torques(model, w, res.s, res.x, robot.qpos_index, robot.dof_index)
    assert np.all(np.abs(tau) <= lim.torque * (1 + 1e-6))
    ratios, _ = worst_ratios(w, res.s, res.x, v=lim.velocity, a=lim.acceleration, j=lim.jerk, a0=a0)
    assert max(ratios.values()) <= 1 + 1e-9, ratios
    if third:  # the torque rate between nodes, from MuJoCo C's torques, and its ramp from the moving start
        dt, h = steps(res.x, res.s)
        rate = np.diff(tau[:-1], axis=0) / h
        assert np.max(np.abs(rate) / lim.torque_rate) <= 1 + 1e-6
        u0 = 0.0 if sddot is None else sddot  # the start's state: its speed and sddot (a two-node profile's u)
        x_held = np.array([res.x[0], res.x[0] + 2 * (res.s[1] - res.s[0]) * u0])
        held = joint_torques(model, w, res.s[:2], x_held, robot.qpos_index, robot.dof_index)[0]
        ramp = (tau[0] - held) / (dt[0] / 2)
        assert np.max(np.abs(ramp) / lim.torque_rate) <= 1 + 1e-6, ramp
        assert np.max(np.abs(ramp) / lim.torque_rate) > 0.1  # a real ramp (the start's torque is not held)


@BACKENDS
def test_infeasible_end_states_say_where_and_why(backend):
    fast = jtotp.retime(LINE, LIMITS, start_velocity=[2.5], backend=backend)
    assert fast.status == jtotp.Status.INFEASIBLE
    assert "start state at node 0 (s = 0)" in fast.message and "velocity limit of joint 'q0'" in fast.message
    short = np.array([[0.0], [0.01]])  # braking from 2 rad/s at 10 rad/s^2 takes 0.2 rad
    res = jtotp.retime(short, LIMITS, start_velocity=[2.0], backend=backend)
    assert res.status == jtotp.Status.INFEASIBLE
    assert "the acceleration limit of joint 'q0' at node" in res.message and "(s = " in res.message, res.message


def test_a_start_too_fast_names_the_joint_whose_side_of_its_limit_binds():
    """Asymmetric velocity limits: joint q0 moves down against its lower limit -0.5, q1 up against its upper 0.8;
    q0's binds (0.6 > 0.5, 0.6 < 0.8), and so does its mirror image's (it named q1 when only the upper limits were
    read)."""
    w = np.array([[0.0, 0.0], [-0.5, 0.5], [-1.0, 1.0]])
    for sign in (1.0, -1.0):
        lower, upper = np.array([-0.5, -10.0]), np.array([10.0, 0.8])
        lim = jtotp.Limits(velocity=(lower, upper) if sign > 0 else (-upper, -lower))
        res = jtotp.retime(sign * w, lim, n_grid=30, backend="highs", start_velocity=sign * np.array([-0.6, 0.6]))
        assert res.status == jtotp.Status.INFEASIBLE
        assert "velocity limit of joint 'q0'" in res.message, res.message


def test_bad_boundary_states_are_errors():
    w = np.array([[0.0, 0.0], [1.0, 1.0]])
    with pytest.raises(ValueError, match=r"start_velocity of path 0 is 45 degrees"):
        jtotp.retime(w, LIMITS, start_velocity=[1.0, 0.0])
    with pytest.raises(ValueError, match="180 degrees"):  # backwards along the path
        jtotp.retime(w, LIMITS, end_velocity=[-1.0, -1.0])
    with pytest.raises(ValueError, match=r"shape \(2,\) or \(1, 2\)"):
        jtotp.retime(w, LIMITS, start_velocity=[1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="start_velocity and start_speed: give one of them"):
        jtotp.retime(w, LIMITS, start_velocity=[1.0, 1.0], start_speed=1.0)
    with pytest.raises(ValueError, match="end_speed must be finite and >= 0"):
        jtotp.retime(w, LIMITS, end_speed=-1.0)
    np.testing.assert_array_equal(jtotp.retime(w, LIMITS, start_speed=2.0).x,  # |qd| along the tangent
                                  jtotp.retime(w, LIMITS, start_velocity=[np.sqrt(2.0)] * 2).x)
    np.testing.assert_array_equal(jtotp.retime(w, LIMITS, start_velocity=[0.0, 0.0]).x, jtotp.retime(w, LIMITS).x)


def test_ipm_batch_of_paths_at_rest_and_moving():
    """One backend="ipm" call with paths at rest and moving (a start, an end, both; jerk-limited, so the ramps
    and floors of the moving ends are in): each path's T is its own one-path solve's, the paths at rest are
    those of a call without moving ends, and T agrees with HiGHS's to 1e-6 (consistency; the references are
    the tests above)."""
    lim = LIMITS.replace(jerk=J)
    lines = np.stack([LINE * f for f in (1.0, 0.8, 1.2, 1.0, 0.9)])
    v0 = np.array([[0.0], [1.0], [0.0], [1.9], [0.0]])
    v1 = np.array([[0.0], [0.0], [1.5], [0.3], [0.0]])
    res = jtotp.retime(lines, lim, n_grid=100, start_velocity=v0, end_velocity=v1, backend="ipm")
    assert np.all(res.ok), res.message
    np.testing.assert_allclose(res.qd[:, 0, 0], v0[:, 0], rtol=1e-12)
    np.testing.assert_allclose(res.qd[:, -1, 0], v1[:, 0], rtol=1e-12)
    for i in range(len(lines)):
        one = jtotp.retime(lines[i], lim, n_grid=100, start_velocity=v0[i], end_velocity=v1[i], backend="ipm")
        assert one.ok, one.message
        np.testing.assert_allclose(float(res.duration[i]), float(one.duration), rtol=1e-9)
    at_rest = [0, 4]
    rest = jtotp.retime(lines[at_rest], lim, n_grid=100, backend="ipm")
    np.testing.assert_allclose(res.duration[at_rest], rest.duration, rtol=1e-12)
    np.testing.assert_allclose(res.x[at_rest], rest.x, rtol=1e-9, atol=1e-12)
    highs = jtotp.retime(lines, lim, n_grid=100, start_velocity=v0, end_velocity=v1, backend="highs")
    np.testing.assert_allclose(res.duration, highs.duration, rtol=1e-6)


def recording_ipm():
    """An IpmBackend that keeps the solutions it returns (before `retime` reads them), and that list."""
    seen = []

    class Recording(jtotp.IpmBackend):
        def solve_batch(self, problems, duals=False):
            seen.append(super().solve_batch(problems, duals))
            return seen[-1]

    return Recording(), seen


def test_ipm_without_a_start_hands_the_path_to_highs_and_leaves_the_batch_alone():
    """A short jerk-limited line that must brake hard from its moving start: the IPM's starts (profiles that
    leave the moving end smoothly) all violate its rows, and nothing proves it infeasible. `retime` then solves
    that path by HiGHS (which needs no start) and says so; the batch's other path is solved as alone."""
    lim = LIMITS.replace(jerk=J)
    lines = np.stack([np.array([[0.0], [0.4]]), LINE])
    v0 = np.array([[1.5], [1.0]])
    highs = jtotp.retime(lines, lim, n_grid=100, start_velocity=v0, backend="highs")
    assert np.all(highs.ok), highs.message
    ipm, seen = recording_ipm()
    res = jtotp.retime(lines, lim, n_grid=100, start_velocity=v0, backend=ipm)
    assert [sol.message == NO_START for sol in seen[0]] == [True, False]  # the case: the IPM alone starts path 1 only
    assert res.ok[0] and "solved by HiGHS" in res.message[0], res.message[0]
    np.testing.assert_allclose(res.duration[0], highs.duration[0], rtol=1e-12)
    assert res.ok[1] and "HiGHS" not in res.message[1], res.message[1]
    one = jtotp.retime(LINE, lim, n_grid=100, start_velocity=v0[1], backend="ipm")
    np.testing.assert_allclose(res.duration[1], one.duration, rtol=1e-9)
    np.testing.assert_allclose(res.duration[1], highs.duration[1], rtol=1e-6)


def test_motion_time_from_moving_ends_matches_central_differences():
    """motion_time's start_speed / end_speed: dT/d(speeds) and dT/d(waypoints) (through the ends' x = (speed /
    |q'|)^2, the ramps from them and T itself) against central differences, on a jerk-limited line and on two
    bundled-robot paths with the data sheet's limits (torque and torque rate too)."""
    import jax
    import jax.numpy as jnp

    eps = 1e-6
    line = jnp.asarray(LINE)
    f = lambda w, a, b: jtotp.motion_time(w, LIMITS.replace(jerk=J), n_grid=200, start_speed=a, end_speed=b, tol=1e-12)
    g = jax.grad(f, argnums=(0, 1, 2))(line, 0.5, 0.3)
    d = jnp.array([[0.0], [1.0]])
    np.testing.assert_allclose(jnp.sum(g[0] * d), (f(line + eps * d, 0.5, 0.3) - f(line - eps * d, 0.5, 0.3)) / (2 * eps),
                               rtol=1e-6)
    np.testing.assert_allclose(g[1], (f(line, 0.5 + eps, 0.3) - f(line, 0.5 - eps, 0.3)) / (2 * eps), rtol=1e-6)
    np.testing.assert_allclose(g[2], (f(line, 0.5, 0.3 + eps) - f(line, 0.5, 0.3 - eps)) / (2 * eps), rtol=1e-6)
    assert g[1] < 0 and g[2] < 0  # a faster start or end saves time

    robot = jtotp.Robot.default()
    wps = jnp.asarray(example_paths()[:2])
    start = jnp.array([0.3, 0.2])
    T = lambda w, a, b, tol=1e-9: jtotp.motion_time(w, robot.limits, robot=robot, start_speed=a, end_speed=b, tol=tol)
    gw, ga, gb = jax.grad(lambda w, a, b: T(w, a, b).sum(), argnums=(0, 1, 2))(wps, start, 0.1)
    fd = lambda shift: (T(*shift(eps), tol=1e-12) - T(*shift(-eps), tol=1e-12)) / (2 * eps)
    d = jnp.asarray(np.random.default_rng(0).normal(size=wps.shape)) * 0.1
    np.testing.assert_allclose(jnp.sum(gw * d, axis=(1, 2)), fd(lambda e: (wps + e * d, start, 0.1)), rtol=1e-4)
    np.testing.assert_allclose(ga, fd(lambda e: (wps, start + e, 0.1)), rtol=1e-5)
    np.testing.assert_allclose(gb, fd(lambda e: (wps, start, 0.1 + e)).sum(), rtol=1e-5)
    assert np.all(T(wps, start, 0.1) < jtotp.motion_time(wps, robot.limits, robot=robot))
    with pytest.raises(ValueError, match="HiGHS"):
        jtotp.motion_time(wps, robot.limits, robot=robot, start_speed=0.2, backend="ipm")
    with pytest.raises(ValueError, match="start_speed must be finite and >= 0"):
        jtotp.motion_time(wps, robot.limits, robot=robot, start_speed=-0.2)


def ruckig_state_duration(v0, a0, v1, a1):
    """Ruckig's time-optimal duration on the jerk-limited line from (v0, a0) to (v1, a1)."""
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [L]
    inp.current_velocity, inp.target_velocity = [v0], [v1]
    inp.current_acceleration, inp.target_acceleration = [a0], [a1]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [V], [A], [J]
    traj = ruckig.Trajectory(1)
    assert ruckig.Ruckig(1).calculate(inp, traj) == ruckig.Result.Working
    return traj.duration


@BACKENDS
@pytest.mark.parametrize("v0,a0,v1,a1", [(0.5, -5.0, 0.0, 0.0), (0.5, 0.0, 0.0, 0.0), (0.5, 5.0, 0.0, 0.0),
                                         (0.0, 5.0, 0.0, 0.0), (1.0, 0.0, 1.0, -5.0), (1.9, -8.0, 0.3, 4.0)])
def test_jerk_limited_line_from_a_moving_accelerating_state_matches_ruckig(v0, a0, v1, a1, backend):
    """start_acceleration / end_acceleration: the line from and to states with an acceleration (from rest too)
    against Ruckig's time-optimal motion between the same states; the nodes' values from scipy's spline within
    the limits, the ramps from and to the given accelerations included; the samples start and end there. Both
    backends (the IPM's program with accelerations is compiled once for these shapes, and shared below)."""
    res = jtotp.retime(LINE, LIMITS.replace(jerk=J), n_grid=400, start_velocity=[v0], end_velocity=[v1],
                       start_acceleration=[a0], end_acceleration=[a1], backend=backend)
    assert res.ok, res.message
    t_ref = ruckig_state_duration(v0, a0, v1, a1)
    assert abs(float(res.duration) / t_ref - 1) <= 0.005, (float(res.duration), t_ref)
    np.testing.assert_allclose(res.end_sddot, [a0 / L, a1 / L], rtol=1e-12)  # q' = L on the line
    ratios, k = worst_ratios(LINE, res.s, res.x, v=V, a=A, j=J, a0=[a0], a1=[a1])
    assert max(ratios.values()) <= 1 + 1e-9, ratios
    assert np.max(np.abs(k["ramps"])) > 0.5 * J  # the ramps from and to the given accelerations shape the ends
    traj = res.sample(1000.0)
    np.testing.assert_allclose([traj.qd[0, 0], traj.qd[-1, 0]], [v0, v1], rtol=1e-2, atol=1e-12)
    np.testing.assert_allclose([traj.qdd[0, 0], traj.qdd[-1, 0]], [a0, a1], rtol=1e-2, atol=1e-12)


def test_ipm_batch_of_paths_at_rest_moving_and_accelerating():
    """One backend="ipm" call with paths at rest, moving (no acceleration given) and accelerating (from rest, and
    from and to moving states), jerk-limited at the Ruckig test's shapes (its compiled program): every path
    solves, starts and ends in its given state, its T agrees with HiGHS's to 1e-7 (consistency; the references
    are the Ruckig tests above), and the paths without a given acceleration have the T of a call without
    accelerations (the moving-end program)."""
    lim = LIMITS.replace(jerk=J)
    lines = np.stack([LINE * f for f in (1.0, 0.8, 1.2, 1.0, 0.9)])
    v0 = np.array([[0.0], [1.0], [0.0], [1.9], [0.5]])
    v1 = np.array([[0.0], [0.0], [1.5], [0.3], [0.0]])
    a0 = np.array([[0.0], [0.0], [5.0], [-8.0], [0.0]])  # a zero on a line: the path's own (q'' = 0)
    a1 = np.array([[0.0], [0.0], [0.0], [4.0], [-5.0]])
    kw = dict(n_grid=400, start_velocity=v0, end_velocity=v1, start_acceleration=a0, end_acceleration=a1)
    res = jtotp.retime(lines, lim, backend="ipm", **kw)
    assert np.all(res.ok), res.message
    np.testing.assert_allclose(res.qd[:, [0, -1], 0], np.concatenate([v0, v1], axis=1), rtol=1e-12)
    q1 = lines[:, -1, 0][:, None]  # q' along each line
    np.testing.assert_allclose(res.end_sddot, np.concatenate([a0, a1], axis=1) / q1, rtol=1e-12, atol=1e-12)
    highs = jtotp.retime(lines, lim, backend="highs", **kw)
    np.testing.assert_allclose(res.duration, highs.duration, rtol=1e-7)
    plain = jtotp.retime(lines[:2], lim, n_grid=400, start_velocity=v0[:2], end_velocity=v1[:2], backend="ipm")
    np.testing.assert_allclose(res.duration[:2], plain.duration, rtol=1e-9)
    traj = res.sample(1000.0)  # the samples leave and reach the given accelerations
    for i in (2, 3, 4):
        np.testing.assert_allclose(traj.qdd[i, [0, traj.lengths[i] - 1], 0], [a0[i, 0], a1[i, 0]], rtol=1e-2,
                                   atol=1e-12)


def test_motion_time_from_accelerating_ends_matches_central_differences():
    """motion_time's start_acceleration / end_acceleration: dT/d(accelerations), dT/d(speeds) and dT/d(waypoints)
    (through the ends' u = (a - q'' x) . q' / |q'|^2 and the ramps from them) against central differences, on a
    jerk-limited line from and to moving accelerating states and from rest, and on a curved 3-joint path whose
    accelerations lie along it (perturbed along q', the only direction that stays an acceleration along the
    path; the waypoints' small steps keep the given ones within retime's check)."""
    import jax
    import jax.numpy as jnp

    eps, lim = 1e-6, LIMITS.replace(jerk=J)
    line = jnp.asarray(LINE)
    f = lambda w, v0, a0, a1: jtotp.motion_time(w, lim, n_grid=200, start_speed=v0, end_speed=0.3,
                                                 start_acceleration=a0, end_acceleration=a1, tol=1e-12)
    x = (line, 0.5, jnp.array([4.0]), jnp.array([-3.0]))
    g = jax.grad(f, argnums=(0, 1, 2, 3))(*x)
    fd = lambda k, d: (f(*[a + eps * d if i == k else a for i, a in enumerate(x)])
                       - f(*[a - eps * d if i == k else a for i, a in enumerate(x)])) / (2 * eps)
    np.testing.assert_allclose(jnp.sum(g[0] * jnp.array([[0.0], [1.0]])), fd(0, jnp.array([[0.0], [1.0]])), rtol=1e-6)
    for k in (1, 2, 3):
        np.testing.assert_allclose(jnp.sum(g[k]), fd(k, 1.0), rtol=1e-6)
    assert g[2][0] < 0 < g[3][0]  # accelerating out of the start, braking into the end: both save time
    rest = lambda w, a0: jtotp.motion_time(w, lim, n_grid=200, start_acceleration=a0, tol=1e-12)
    g_rest = jax.grad(rest, argnums=1)(line, jnp.array([4.0]))
    np.testing.assert_allclose(g_rest[0], (rest(line, jnp.array([4.0 + eps])) - rest(line, jnp.array([4.0 - eps])))
                               / (2 * eps), rtol=1e-6)
    starts = jnp.array([[2.0], [4.0]])  # vmapped (and its gradient traced) as one call each
    np.testing.assert_allclose(jax.vmap(lambda a: rest(line, a))(starts), [rest(line, a) for a in starts], rtol=1e-12)
    np.testing.assert_allclose(jax.vmap(jax.grad(rest, argnums=1), in_axes=(None, 0))(line, starts)[1], g_rest,
                               rtol=1e-9)

    wps = jnp.asarray(np.random.default_rng(5).uniform(-1, 1, (5, 3)))
    lim3 = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=50.0)
    _, d1, d2 = spline_derivatives(np.asarray(wps), np.array([0.0, 1.0]))
    x0 = (0.2 / np.linalg.norm(d1[0])) ** 2
    a0, a1 = d2[0] * x0 + 0.05 * d1[0], -0.02 * d1[1]  # out of a moving start faster; into the rest end braking
    T = lambda w, a, b, tol=1e-9: jtotp.motion_time(w, lim3, start_speed=0.2, start_acceleration=a,
                                                    end_acceleration=b, tol=tol)
    gw, ga, gb = jax.grad(T, argnums=(0, 1, 2))(wps, jnp.asarray(a0), jnp.asarray(a1))
    central = lambda shift: (T(*shift(eps), tol=1e-12) - T(*shift(-eps), tol=1e-12)) / (2 * eps)
    d = jnp.asarray(np.random.default_rng(6).normal(size=wps.shape)) * 0.1
    np.testing.assert_allclose(jnp.sum(gw * d), central(lambda e: (wps + e * d, a0, a1)), rtol=1e-4)
    np.testing.assert_allclose(ga @ d1[0], central(lambda e: (wps, a0 + e * d1[0], a1)), rtol=1e-5)
    np.testing.assert_allclose(gb @ d1[1], central(lambda e: (wps, a0, a1 + e * d1[1])), rtol=1e-5)
    assert float(ga @ d1[0]) < 0 < float(gb @ d1[1])


def test_ipm_without_a_start_next_to_an_accelerating_end_hands_it_to_highs():
    """A short jerk-limited line from a fast accelerating start: the IPM's starts (profiles that leave the end
    with its acceleration, `ipm._turn`) all violate its rows, and nothing proves it infeasible: `retime` solves
    it by HiGHS and says so; the batch's other path is solved by the IPM."""
    lim = LIMITS.replace(jerk=J)
    lines = np.stack([LINE * 0.2, LINE])  # 0.4 rad from 1.5 rad/s, accelerating at 3 rad/s^2
    v0, a0 = np.array([[1.5], [0.5]]), np.array([[3.0], [-5.0]])
    kw = dict(n_grid=400, start_velocity=v0, start_acceleration=a0)
    highs = jtotp.retime(lines, lim, backend="highs", **kw)
    assert np.all(highs.ok), highs.message
    ipm, seen = recording_ipm()
    res = jtotp.retime(lines, lim, backend=ipm, **kw)
    assert [sol.message == NO_START for sol in seen[0]] == [True, False]
    assert "accelerating" in NO_START
    assert res.ok[0] and "solved by HiGHS" in res.message[0], res.message[0]
    np.testing.assert_allclose(res.duration[0], highs.duration[0], rtol=1e-12)
    assert res.ok[1] and "HiGHS" not in res.message[1], res.message[1]
    np.testing.assert_allclose(res.duration[1], highs.duration[1], rtol=1e-7)


def test_second_order_line_from_an_accelerating_state():
    """Without a jerk limit the acceleration may step at the ends (as at every node): the given one must lie
    within the acceleration limit itself (else INFEASIBLE, naming it), is the samples' first, and the time is
    Ruckig's second-order one from that speed."""
    res = jtotp.retime(LINE, LIMITS, n_grid=400, start_velocity=[0.5], start_acceleration=[-5.0])
    assert res.ok, res.message
    assert abs(float(res.duration) / ruckig_duration(0.5, 0.0) - 1) <= 0.005
    traj = res.sample(1000.0)
    np.testing.assert_allclose(traj.qdd[0, 0], -5.0, rtol=1e-2)
    assert traj.qdd[1, 0] > 9.0  # then at once the first segment's (full) acceleration
    over = jtotp.retime(LINE, LIMITS, n_grid=400, start_velocity=[0.5], start_acceleration=[-12.0])
    assert over.status == jtotp.Status.INFEASIBLE
    assert ("start_acceleration's joint acceleration -12 at joint 'q0' is beyond its acceleration limit -10 at node 0 "
            "(s = 0)") in over.message, over.message


def test_jerk_limited_path_split_where_it_accelerates():
    """Joining segments: a jerk-limited path split at a node where it accelerates (acceleration-limited, not at
    cruise speed), retimed as two segments, the first to the whole's state there (velocity and acceleration),
    the second from the first's end state as its result gives it, is no faster than the whole and within 1% of
    it. At sddot = 0 (no end accelerations) the first segment cannot end in that state at all."""
    w = np.random.default_rng(3).uniform(-1, 1, (6, 3))
    s = np.linspace(0.0, 1.0, 401)
    q, dq, ddq = spline_derivatives(w, s)
    lim = jtotp.Limits(velocity=[1.0, 1.5, 2.0], acceleration=(-4.0, 6.0), jerk=30.0)
    whole = jtotp.retime(jtotp.SampledPath(s, q, dq, ddq), lim)
    assert whole.ok, whole.message
    k = 70  # the whole is at its acceleration limit there, speeding up (its sddot about 0.24)
    u = np.diff(whole.x) / (2 * np.diff(s))
    sddot = 0.5 * (u[k - 1] + u[k])  # the time law's at node k (the mean of its two sides)
    assert sddot > 0.2
    qd, qdd = dq[k] * np.sqrt(whole.x[k]), ddq[k] * whole.x[k] + dq[k] * sddot

    def part(sl, a, b):  # the same geometry over [0, 1]: q'(sigma) = q'(s) (b - a), q'' (b - a)^2
        return jtotp.SampledPath((s[sl] - a) / (b - a), q[sl], dq[sl] * (b - a), ddq[sl] * (b - a) ** 2)

    first, second = part(slice(0, k + 1), 0.0, s[k]), part(slice(k, None), s[k], 1.0)
    one = jtotp.retime(first, lim, end_velocity=qd, end_acceleration=qdd)
    assert one.ok, one.message
    v_end = one.qd[-1]  # the first's end state from its result
    a_end = first.ddq[-1] * one.x[-1] + first.dq[-1] * one.end_sddot[1]
    np.testing.assert_allclose(a_end, qdd, rtol=1e-9)
    two = jtotp.retime(second, lim, start_velocity=v_end, start_acceleration=a_end)
    assert two.ok, two.message
    total = float(one.duration) + float(two.duration)
    assert total >= float(whole.duration) * (1 - 1e-9), (total, float(whole.duration))  # no faster than the whole
    assert total <= float(whole.duration) * 1.01, (total, float(whole.duration))
    assert not jtotp.retime(first, lim, end_velocity=qd).ok  # sddot = 0 at the join: no such end


@pytest.mark.parametrize("k", [245, 260, 35])
def test_jerk_limited_path_joined_where_its_jerk_or_velocity_binds(k):
    """Joins that the SLP reported INFEASIBLE before its elastic start (`slp._restore`) and the end states' snap
    to their caps: at k = 245 and 260 the whole's jerk is at its limit next to the join (its mean step there at
    the limit within 1e-6), at k = 35 its speed is at the velocity limit (the end state equal to the cap, to
    rounding). The first segment ends in the time law's state at node k (the mean of its two sides' sddot), the
    second starts from the first's end state; each segment's nodes satisfy the limits (from scipy's spline),
    and together they take the whole's time (no faster, within 1e-9)."""
    w = np.random.default_rng(3).uniform(-1, 1, (6, 3))
    s = np.linspace(0.0, 1.0, 401)
    q, dq, ddq = spline_derivatives(w, s)
    v, a, j = [1.0, 1.5, 2.0], (-4.0, 6.0), 30.0
    lim = jtotp.Limits(velocity=v, acceleration=a, jerk=j)
    whole = jtotp.retime(jtotp.SampledPath(s, q, dq, ddq), lim)
    assert whole.ok, whole.message
    ratios, kin = worst_ratios(w, s, whole.x, v=v, a=a, j=j)
    assert max(ratios.values()) <= 1 + 1e-9
    near = np.abs(kin["jerk"][k - 3:k + 1]).max() / j if k != 35 else np.max(kin["qd"][k] / np.array(v))
    assert near >= 1 - 1e-6, near  # the premise: a jerk (velocity) limit binds at the join
    u = np.diff(whole.x) / (2 * np.diff(s))
    qd, qdd = dq[k] * np.sqrt(whole.x[k]), ddq[k] * whole.x[k] + dq[k] * 0.5 * (u[k - 1] + u[k])

    def part(sl, lo, hi):
        return jtotp.SampledPath((s[sl] - lo) / (hi - lo), q[sl], dq[sl] * (hi - lo), ddq[sl] * (hi - lo) ** 2)

    first, second = part(slice(0, k + 1), 0.0, s[k]), part(slice(k, None), s[k], 1.0)
    one = jtotp.retime(first, lim, end_velocity=qd, end_acceleration=qdd)
    assert one.ok, one.message
    a_end = first.ddq[-1] * one.x[-1] + first.dq[-1] * one.end_sddot[1]
    two = jtotp.retime(second, lim, start_velocity=one.qd[-1], start_acceleration=a_end)
    assert two.ok, two.message
    for res, sl, ends in ((one, slice(0, k + 1), dict(a1=qdd)), (two, slice(k, None), dict(a0=a_end))):
        t_scale = s[sl][-1] - s[sl][0]  # the part's x is sdot^2 of its own [0, 1]: x (hi - lo)^2 on the whole's s
        ratios, _ = worst_ratios(w, s[sl], res.x * t_scale ** 2, v=v, a=a, j=j, **ends)
        assert max(ratios.values()) <= 1 + 1e-9, ratios
    total = float(one.duration) + float(two.duration)
    assert float(whole.duration) * (1 - 1e-9) <= total <= float(whole.duration) * (1 + 1e-9), (total, whole.duration)


def test_join_without_a_feasible_start_says_so():
    """A join whose end state the elastic start cannot reach (k = 265 of the path above: its acceleration, the
    mean of the node's two sides, against the jerk rows next to the end) is INFEASIBLE naming the row next to
    the end and how it was found; with too few LPs for the search, MAX_ITER with no profile; the one-shot
    baselines (no re-linearisation, so no elastic start) report INFEASIBLE as before."""
    w = np.random.default_rng(3).uniform(-1, 1, (6, 3))
    s = np.linspace(0.0, 1.0, 401)
    q, dq, ddq = spline_derivatives(w, s)
    lim = jtotp.Limits(velocity=[1.0, 1.5, 2.0], acceleration=(-4.0, 6.0), jerk=30.0)
    whole = jtotp.retime(jtotp.SampledPath(s, q, dq, ddq), lim)
    u, k = np.diff(whole.x) / (2 * np.diff(s)), 265
    qd, qdd = dq[k] * np.sqrt(whole.x[k]), ddq[k] * whole.x[k] + dq[k] * 0.5 * (u[k - 1] + u[k])
    first = jtotp.SampledPath(s[:k + 1] / s[k], q[:k + 1], dq[:k + 1] * s[k], ddq[:k + 1] * s[k] ** 2)
    ends = dict(end_velocity=qd, end_acceleration=qdd)
    res = jtotp.retime(first, lim, **ends)
    assert res.status == jtotp.Status.INFEASIBLE, res.message
    assert "at node 264 (s = 0.996226) cannot be met next to the moving end's state, where an elastic search" in res.message
    short = jtotp.retime(first, lim, max_iter=4, **ends)
    assert short.status == jtotp.Status.MAX_ITER and short.message.endswith("no profile kept"), short.message
    assert np.all(short.x == 0)
    for baseline in ("tangent", "pseudo"):
        res = jtotp.retime(first, lim, third_order=baseline, **ends)
        assert res.status == jtotp.Status.INFEASIBLE, res.message


def test_bad_end_accelerations_are_errors():
    w = np.array([[0.0, 0.0], [1.0, 1.0]])  # q' = (1, 1), q'' = 0
    jerk = LIMITS.replace(jerk=J)
    with pytest.raises(ValueError, match=r"start_acceleration of path 0 is not an acceleration along the path at "
                                         r"s = 0: its component off the tangent q' is 0.707107 away"):
        jtotp.retime(w, jerk, start_velocity=[1.0, 1.0], start_acceleration=[1.0, 0.0])
    with pytest.raises(ValueError, match=r"end_acceleration of path 1 .* it must be \[0.5, 0.5\]"):
        jtotp.retime(np.stack([w, w]), jerk, end_velocity=[1.0, 1.0], end_acceleration=[[1.0, 1.0], [0.0, 1.0]])
    with pytest.raises(ValueError, match=r"start_acceleration: expected joint accelerations of shape \(2,\) or "
                                         r"\(1, 2\), got \(3,\)"):
        jtotp.retime(w, jerk, start_acceleration=[1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match=r"end_acceleration: expected joint accelerations of shape \(2,\) or "
                                         r"\(2, 2\), got \(3, 2\)"):
        jtotp.retime(np.stack([w, w]), jerk, end_acceleration=np.ones((3, 2)))
    with pytest.raises(ValueError, match="end_acceleration contains NaN"):
        jtotp.retime(w, jerk, end_acceleration=[np.nan, 0.0])
    with pytest.raises(ValueError, match="backwards"):  # from rest it must point forward along the path
        jtotp.retime(w, jerk, start_acceleration=[-1.0, -1.0])
    # on a curved path the given acceleration must carry q'' sdot^2 (scipy's spline: jtotp's to rounding)
    curved = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 0.0]])
    _, dq, ddq = spline_derivatives(curved, np.array([0.0]))
    ok = jtotp.retime(curved, jerk, start_velocity=dq[0] * 0.5, start_acceleration=ddq[0] * 0.25 + dq[0] * 2.0)
    assert ok.ok, ok.message
    np.testing.assert_allclose(ok.end_sddot, [2.0, 0.0], rtol=1e-9)
    with pytest.raises(ValueError, match="not an acceleration along the path"):
        jtotp.retime(curved, jerk, start_velocity=dq[0] * 0.5, start_acceleration=dq[0] * 2.0)
    # braking at the limit from 0.01 rad/s: the jerk cannot turn it before it would reverse
    res = jtotp.retime(LINE, jerk, start_velocity=[0.01], start_acceleration=[-10.0])
    assert res.status == jtotp.Status.INFEASIBLE
    assert ("decelerates too hard for the start's speed under the jerk limit of joint 'q0' at node 0 (s = 0)"
            in res.message), res.message
