"""motion_time gradients against central finite differences, under jit / vmap / grad of a batched sum."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jtotp
from jtotp.examples import example_paths

# the FD evaluations converge tighter than the default, so that FD noise stays below 1e-6: HiGHS's, on every
# device (the default backend may be the IPM, whose tolerance is its own: on an H200, with the IPM's FD, the
# jerk-100 case failed at a median of 1.35e-7 against its 1e-7)
FD_TOL = 1e-11
# T* is piecewise smooth: its active set changes at kinks. Steps of 1e-4 were seen to straddle one (path 9 of the
# first test: one-sided FD -0.3972 / -0.5103 at 1e-4, -0.3970 / -0.3970 at 1e-5, analytic -0.39698), so steps
# here are 1e-5 relative.
EPS = 1e-5


def fd_directional(f, x, d, eps):
    return (f(x + eps * d) - f(x - eps * d)) / (2 * eps)


def check(analytic, fd, median=1e-4, worst=1e-2):
    rel = np.abs(np.asarray(analytic) - np.asarray(fd)) / np.maximum(np.abs(np.asarray(fd)), 1e-8)
    assert np.median(rel) <= median, rel
    assert np.max(rel) <= worst, rel
    return rel


KINEMATIC = [jtotp.Limits(velocity=2.0, acceleration=10.0), jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=100.0)]
# what the method gives on these cases (measured: median 9.4e-10 and worst 4.9e-7 jerk-free, 9.2e-9 and 6.0e-4 at
# jerk 100; the worst at jerk 100 is a path whose active set nearly changes within the step), with a margin
WAYPOINT_TOL = {"jerk-free": (1e-8, 1e-5), "jerk-100": (1e-7, 2e-3)}


@pytest.mark.parametrize("limits,tol", list(zip(KINEMATIC, WAYPOINT_TOL.values())), ids=list(WAYPOINT_TOL))
def test_waypoint_gradients_match_finite_differences(limits, tol):
    rng = np.random.default_rng(0)
    wps = jnp.asarray(rng.uniform(-1, 1, (12, 5, 7)))
    grad = jax.grad(lambda w: jtotp.motion_time(w, limits).sum())(wps)
    d = jnp.asarray(rng.normal(size=wps.shape))
    fd = fd_directional(lambda w: jtotp.motion_time(w, limits, tol=FD_TOL, backend="highs"), wps, d, EPS)
    check(jnp.sum(grad * d, axis=(1, 2)), fd, *tol)


@pytest.mark.parametrize("kind", ["velocity", "acceleration", "jerk"])
def test_limit_gradients_match_finite_differences(kind):
    rng = np.random.default_rng(1)
    wps = jnp.asarray(rng.uniform(-1, 1, (10, 5, 7)))
    base = KINEMATIC[1]
    value = jnp.asarray(rng.uniform(0.8, 1.2, 7)) * float(getattr(base, kind))
    f = lambda v, **kw: jtotp.motion_time(wps, base.replace(**{kind: v}), **kw)
    jac = jax.jacfwd(f)(value)  # (10, 7): forward mode works too
    dv = jnp.asarray(rng.normal(size=7)) * value
    # measured: median 1e-10 to 4e-9, worst 3.3e-6 (acceleration)
    check(jac @ dv, fd_directional(lambda v: f(v, tol=FD_TOL, backend="highs"), value, dv, EPS), 1e-7, 1e-4)


@pytest.fixture(scope="module")
def panda():
    robot = jtotp.Robot.default()
    # every limit a (7,) array, so that all gradients below share one compilation of MJX's derivative
    lim = robot.limits.replace(jerk=np.full(7, 200.0), torque=0.5 * np.asarray(robot.limits.torque),
                               torque_rate=np.full(7, 300.0))
    return robot, lim, jnp.asarray(example_paths()[:10])


def test_gradients_with_torque_limits(panda):
    robot, lim, wps = panda
    rng = np.random.default_rng(2)
    T, status = jtotp.motion_time(wps, lim, robot=robot, has_aux=True)
    assert np.all(status == jtotp.Status.OK)
    grad = jax.grad(lambda w: jtotp.motion_time(w, lim, robot=robot).sum())(wps)
    d = jnp.asarray(rng.normal(size=wps.shape)) * 0.1
    fd = fd_directional(lambda w: jtotp.motion_time(w, lim, robot=robot, tol=FD_TOL, backend="highs"), wps, d, EPS)
    check(jnp.sum(grad * d, axis=(1, 2)), fd)
    for kind in ("velocity", "acceleration", "jerk", "torque", "torque_rate"):
        value = jnp.asarray(getattr(lim, kind), jnp.float64)
        f = lambda v, **kw: jtotp.motion_time(wps, lim.replace(**{kind: v}), robot=robot, **kw).sum()
        g = jax.grad(f)(value)
        dv = value * jnp.asarray(rng.uniform(0.5, 1.5, 7))
        fd = fd_directional(lambda v: f(v, tol=FD_TOL, backend="highs"), value, dv, EPS)
        assert abs(float(g @ dv)) > 1e-6, kind  # each limit binds somewhere on these paths
        check(g @ dv, fd)


def test_gradients_of_one_robot_share_its_reverse_pass_through_mjx(panda):
    """Other grids and limit families compile their Lagrangian's gradient again, never MJX's reverse pass (the
    costly compilation, one per robot model): equal grads for equal inputs from either."""
    from jtotp import _cache

    robot, lim, wps = panda
    grad = lambda lim, n: jax.grad(lambda w: jtotp.motion_time(w, lim, robot=robot, n_grid=n).sum())(wps[:2])
    first = grad(lim.replace(torque_rate=None), 30)
    # its torque rows are active (half the data sheet's torque): the reverse pass ran, so it is compiled
    assert robot.pull_back_program()._executables
    before = len(_cache.COMPILED)
    second = grad(lim, 40)
    new = _cache.COMPILED[before:]
    assert "gradient" in new and not any("-vjp-" in name for name in new), new
    assert np.all(np.isfinite(second)) and np.any(second != 0) and np.any(first != second)


def test_jit_vmap_and_batched_sum_agree():
    rng = np.random.default_rng(3)
    wps = jnp.asarray(rng.uniform(-1, 1, (4, 5, 3)))
    lim = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=jnp.asarray(100.0))
    single = lambda w: jtotp.motion_time(w, lim)
    g_sum = jax.grad(lambda w: jtotp.motion_time(w, lim).sum())(wps)
    g_vmap = jax.vmap(jax.grad(single))(wps)
    g_jit = jax.jit(jax.grad(lambda w: jtotp.motion_time(w, lim).sum()))(wps)
    g_loop = jnp.stack([jax.grad(single)(w) for w in wps])
    np.testing.assert_allclose(g_vmap, g_sum, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g_jit, g_sum, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g_loop, g_sum, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(jax.jit(single)(wps[0]), single(wps[0]), rtol=1e-12)
    d = jnp.asarray(rng.normal(size=wps.shape))
    check(jnp.sum(g_vmap * d, axis=(1, 2)),
          fd_directional(lambda w: jtotp.motion_time(w, lim, tol=FD_TOL, backend="highs"), wps, d, EPS))
    # vmap over limits: each element has its own jerk limit
    jerks = jnp.asarray([80.0, 100.0, 150.0])
    per = jax.vmap(lambda j: jtotp.motion_time(wps[0], lim.replace(jerk=j)))(jerks)
    for j, t in zip(jerks, per):
        np.testing.assert_allclose(t, jtotp.motion_time(wps[0], lim.replace(jerk=j)), rtol=1e-12)


def test_checkpoint_and_disable_jit_give_the_plain_gradient():
    """Under jax.checkpoint (the forward solve in a callback whose outputs the gradient's rule takes as arguments:
    closed over, they leaked out of the checkpoint's trace) and under jax.disable_jit (jtotp's programs run op by
    op, as the user's own jitted code then does): the value and gradient of a plain call."""
    w = jnp.asarray(np.random.default_rng(4).uniform(-1, 1, (5, 3)))
    lim = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=100.0)
    f = lambda v: jtotp.motion_time(v, lim, n_grid=30, backend="highs")
    T, g = jax.value_and_grad(f)(w)
    T_c, g_c = jax.value_and_grad(jax.checkpoint(f))(w)
    with jax.disable_jit():
        T_d, g_d = jax.value_and_grad(f)(w)
    for T_x, g_x in ((T_c, g_c), (T_d, g_d)):
        np.testing.assert_allclose(T_x, T, rtol=1e-12)
        np.testing.assert_allclose(g_x, g, rtol=1e-9, atol=1e-12)
    assert np.all(np.isfinite(g)) and np.any(g != 0)


def test_failed_paths_get_zero_gradient_and_a_status():
    rng = np.random.default_rng(4)
    wps = rng.uniform(-1, 1, (3, 5, 3))
    wps[1, 2, 1] = np.nan
    lim = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=100.0)
    T, status = jtotp.motion_time(jnp.asarray(wps), lim, has_aux=True)
    assert list(status) == [jtotp.Status.OK, jtotp.Status.INVALID_INPUT, jtotp.Status.OK]
    g = jax.grad(lambda w: jtotp.motion_time(w, lim).sum())(jnp.asarray(wps))
    assert np.all(np.isfinite(g)) and np.all(g[1] == 0) and np.any(g[0] != 0)


def test_endpoint_gradients_are_included():
    wp = jnp.asarray(np.random.default_rng(5).uniform(-1, 1, (4, 2)))
    g = jax.grad(lambda w: jtotp.motion_time(w, jtotp.Limits(velocity=1.0, acceleration=3.0)))(wp)
    assert np.all(np.abs(g[0]) > 0) and np.all(np.abs(g[-1]) > 0)
