"""Bad input, degenerate paths and failure isolation; property-based checks over random paths and limits."""

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

import jtotp
import jtotp.examples
from reference import worst_ratios

LIM = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=100.0)


@st.composite
def problems(draw):
    dof = draw(st.integers(1, 7))
    w = draw(st.integers(2, 12))
    scale = 10 ** draw(st.floats(-3, 1))
    seed = draw(st.integers(0, 2**31 - 1))
    wp = np.random.default_rng(seed).uniform(-scale, scale, (w, dof))
    v = 10 ** draw(st.floats(-1, 1))
    a = 10 ** draw(st.floats(-0.5, 1.7))
    j = draw(st.one_of(st.none(), st.floats(1, 4).map(lambda e: 10**e)))
    return wp, v, a, j


@given(problems())
# found by the nightly run: the warm simplex ended with status 'unknown' (the backend now retries cold, then IPM)
@example((np.array([[0.23643249], [9.00927393], [-7.11680775]]), 0.1, 1.0, 1e4))
@example((np.array([0.23643249, 9.00927393, -7.11680775, 8.97298894, -3.76337096, -1.53347102, 6.55405188,
                    -1.81601727, 0.99187375, -9.44881774])[:, None], 0.1, 10.0, 100.0))  # needed another scaling
def test_random_paths_satisfy_every_limit(problem):
    wp, v, a, j = problem
    res = jtotp.retime(wp, jtotp.Limits(velocity=v, acceleration=a, jerk=j), n_grid=50)
    assert res.status in (jtotp.Status.OK, jtotp.Status.MAX_ITER), res.message
    assert np.all(np.isfinite(res.x)) and np.isfinite(res.duration) and res.duration > 0
    ratios, _ = worst_ratios(wp, res.s, res.x, v=v, a=a, j=j)  # feasible also at MAX_ITER (best iterate)
    assert max(ratios.values()) <= 1 + 1e-9, ratios
    assert res.ok, res.message


@given(problems(), st.sampled_from(["velocity", "acceleration"]), st.floats(0.3, 0.95))
def test_tightening_a_limit_never_shortens_the_jerk_free_motion(problem, kind, factor):
    wp, v, a, _ = problem
    lim = jtotp.Limits(velocity=v, acceleration=a)
    base = jtotp.retime(wp, lim, n_grid=50)
    tight = jtotp.retime(wp, lim.replace(**{kind: factor * getattr(lim, kind)}), n_grid=50)
    assert base.ok and tight.ok
    assert tight.duration >= base.duration * (1 - 1e-9)


def test_tightening_torque_never_shortens_the_jerk_free_motion():
    robot = jtotp.Robot.default()
    paths = jtotp.examples.example_paths()[:4]
    lim = robot.limits.replace(jerk=None, torque_rate=None)
    durations = [jtotp.retime(paths, lim.replace(torque=f * np.asarray(robot.limits.torque)), robot=robot).duration
                 for f in (1.0, 0.6, 0.45, 0.35)]
    assert np.all(np.diff(np.stack(durations), axis=0) >= -1e-9 * np.stack(durations)[1:])


def test_batch_with_bad_paths_leaves_the_others_bit_identical():
    rng = np.random.default_rng(0)
    wps = rng.uniform(-1, 1, (100, 5, 3))
    bad = [3, 17, 42, 77, 99]
    wps[3, 1, 0] = np.nan
    wps[17, 4, 2] = np.inf
    wps[42] = 0.5  # zero length: OK, duration 0
    wps[77, 2] = wps[77, 1]  # repeated waypoint: merged
    wps[99, 0, 1] = -np.nan
    res = jtotp.retime(wps, LIM)
    assert [res.status[i] for i in bad] == [jtotp.Status.INVALID_INPUT, jtotp.Status.INVALID_INPUT, jtotp.Status.OK,
                                            jtotp.Status.OK, jtotp.Status.INVALID_INPUT]
    assert res.duration[42] == 0 and res.duration[77] > 0
    assert np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.duration))
    good = [i for i in range(100) if i not in bad]
    alone = jtotp.retime(wps[good], LIM)
    np.testing.assert_array_equal(res.x[good], alone.x)
    np.testing.assert_array_equal(res.duration[good], alone.duration)


def test_deterministic_across_runs_and_worker_counts():
    wps = np.random.default_rng(1).uniform(-1, 1, (12, 5, 4))
    one = jtotp.retime(wps, LIM, workers=1)
    for workers in (1, 2, 4):
        again = jtotp.retime(wps, LIM, workers=workers)
        np.testing.assert_array_equal(again.x, one.x)
        np.testing.assert_array_equal(again.duration, one.duration)


@pytest.mark.parametrize("waypoints", [
    np.array([[0.0, 0.0], [1.0, 0.5], [1.0, 0.5], [2.0, -1.0]]),       # repeated consecutive waypoints
    np.array([[0.0, 0.3], [1.0, 0.3], [2.0, 0.3]]),                    # a joint that never moves
    np.array([[0.0, 0.0], [1.0, 1.0], [0.0, 0.0]]),                    # a cusp: q' = 0 for every joint
    np.array([[0.0], [1e-6]]), np.array([[0.0], [1e3]]),               # very short and very long
])
def test_degenerate_paths_give_finite_feasible_results(waypoints):
    res = jtotp.retime(waypoints, LIM)
    assert res.ok, res.message
    assert np.all(np.isfinite(res.x)) and np.isfinite(res.duration) and res.duration > 0
    merged = waypoints[np.concatenate([[True], np.any(np.diff(waypoints, axis=0) != 0, axis=1)])]
    ratios, _ = worst_ratios(merged, res.s, res.x, v=2.0, a=10.0, j=100.0)
    assert max(ratios.values()) <= 1 + 1e-9


@pytest.mark.parametrize("k", [1e-3, 1e9])
def test_very_tight_and_very_loose_limits(k):
    wp = np.random.default_rng(2).uniform(-1, 1, (5, 3))
    lim = jtotp.Limits(velocity=2.0 * k, acceleration=10.0 * k, jerk=100.0 * k)
    res = jtotp.retime(wp, lim)
    assert res.ok, res.message
    ratios, _ = worst_ratios(wp, res.s, res.x, v=2.0 * k, a=10.0 * k, j=100.0 * k)
    assert max(ratios.values()) <= 1 + 1e-9


class ExplodingBackend(jtotp.HighsBackend):
    def model(self, *args):
        raise RuntimeError("simulated solver crash")


def test_solver_failure_is_a_per_path_status():
    res = jtotp.retime(np.random.default_rng(3).uniform(-1, 1, (3, 4, 2)), LIM, backend=ExplodingBackend())
    assert np.all(res.status == jtotp.Status.SOLVER_ERROR)
    assert "simulated solver crash" in res.message[0] and np.all(np.isfinite(res.x))


def test_max_iter_keeps_a_feasible_iterate():
    wp = np.random.default_rng(4).uniform(-0.2, 0.2, (5, 7))
    res = jtotp.retime(wp, LIM, max_iter=3)
    assert res.status == jtotp.Status.MAX_ITER
    ratios, _ = worst_ratios(wp, res.s, res.x, v=2.0, a=10.0, j=100.0)
    assert max(ratios.values()) <= 1 + 1e-9 and res.duration > 0


def test_repeated_waypoints_are_invalid_for_motion_time():
    import jax.numpy as jnp

    wp = jnp.asarray([[0.0, 0.0], [1.0, 0.5], [1.0, 0.5], [2.0, -1.0]])
    T, status = jtotp.motion_time(wp, LIM, has_aux=True)
    assert status == jtotp.Status.INVALID_INPUT
