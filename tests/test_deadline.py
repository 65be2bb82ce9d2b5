"""retime(..., time_limit=seconds): paths still iterating at the deadline keep their best feasible iterate with
Status.TIME_LIMIT; checked against limits recomputed from scipy's spline (tests/reference.py). The IPM: the paths
of the calls not started by the deadline get HiGHS's first feasible iterate; an IPM program not compiled yet is
not started under a deadline."""

import time

import numpy as np
import pytest

import jtotp
from reference import worst_ratios

V, A, J = 2.0, 10.0, 100.0
LIMITS = jtotp.Limits(velocity=V, acceleration=A, jerk=J)


@pytest.fixture(scope="module")
def runs():
    paths = np.random.default_rng(7).uniform(-1, 1, (8, 5, 7))
    jtotp.retime(paths, LIMITS, backend="highs", workers=1)  # compiled: the budget below is the solver's
    start = time.perf_counter()
    best = jtotp.retime(paths, LIMITS, backend="highs", workers=1)
    elapsed = time.perf_counter() - start
    first = jtotp.retime(paths, LIMITS, backend="highs", workers=1, time_limit=0.0)
    # 3 ms per path, or less on a machine fast enough to finish in that
    budget = jtotp.retime(paths, LIMITS, backend="highs", workers=1, time_limit=min(0.003 * len(paths), elapsed / 4))
    return paths, best, first, budget


def test_every_path_is_feasible_and_between_the_first_iterate_and_the_optimum(runs):
    paths, best, first, budget = runs
    assert np.all(best.status == jtotp.Status.OK)
    assert np.all(first.status == jtotp.Status.TIME_LIMIT)
    assert all("time limit reached" in m for m in first.message)
    assert np.any(budget.status == jtotp.Status.TIME_LIMIT), budget.message
    assert np.all((budget.status == jtotp.Status.TIME_LIMIT) | (budget.status == jtotp.Status.OK))
    assert np.all(first.duration > best.duration * (1 + 1e-6))  # the first iterate is not the optimum
    for res in (first, budget):
        assert np.all(res.duration >= best.duration * (1 - 1e-9))
        assert np.all(res.duration <= first.duration * (1 + 1e-9))
        for i, w in enumerate(paths):
            ratios, k = worst_ratios(w, res.s, res.x[i], V, A, J)
            assert max(ratios.values()) <= 1 + 1e-6, (i, ratios)
            np.testing.assert_allclose(k["duration"], res.duration[i], rtol=1e-12)


def test_time_limit_is_checked():
    w = np.array([[0.0, 0.0], [1.0, 1.0]])
    for bad in (-1.0, np.inf, np.nan):
        with pytest.raises(ValueError, match="time_limit"):
            jtotp.retime(w, LIMITS, time_limit=bad)


def test_ipm_under_a_deadline(runs):
    """With the IPM: at time_limit 0 no call starts and every path gets HiGHS's first feasible iterate (equal to
    HiGHS's own at time_limit 0), feasible; with a budget it does not reach, the IPM's own solution."""
    paths, best, first, _ = runs
    ipm = jtotp.retime(paths, LIMITS, backend="ipm")  # compiled: the deadline below is the solver's
    assert np.all(ipm.status == jtotp.Status.OK)
    np.testing.assert_allclose(ipm.duration, best.duration, rtol=1e-8)
    none = jtotp.retime(paths, LIMITS, backend="ipm", time_limit=0.0)
    assert np.all(none.status == jtotp.Status.TIME_LIMIT), none.message
    assert all("the interior-point backend did not start this path" in m for m in none.message), none.message
    np.testing.assert_allclose(none.duration, first.duration, rtol=1e-12)
    for i, w in enumerate(paths):
        ratios, _ = worst_ratios(w, none.s, none.x[i], V, A, J)
        assert max(ratios.values()) <= 1 + 1e-6, (i, ratios)
    ample = jtotp.retime(paths, LIMITS, backend="ipm", time_limit=600.0)
    assert np.all(ample.status == jtotp.Status.OK)
    np.testing.assert_array_equal(ample.duration, ipm.duration)
    assert all("Newton steps" in m for m in ample.message)


def test_ipm_not_compiled_is_not_started_under_a_deadline(runs):
    paths = runs[0][:2]
    res = jtotp.retime(paths, LIMITS, backend="ipm", n_grid=37, time_limit=600.0)  # a grid no test compiles
    assert np.all(res.status == jtotp.Status.OK), res.message
    assert all("LPs" in m for m in res.message), res.message  # solved by HiGHS


def test_ipm_calls_after_the_deadline_do_not_start(runs, monkeypatch):
    """The IPM's clock past the deadline after its first check (one thread): the first call's paths are the IPM's
    own solution, the paths of the later calls HiGHS's (which, its clock not being past the deadline, converges
    here), each in its input slot."""
    from jtotp import ipm

    paths, best, _, _ = runs
    jtotp.retime(paths, LIMITS, backend="ipm")  # compiled: a deadline starts only a compiled program
    clock = iter([-np.inf])
    monkeypatch.setattr(ipm, "time", type("Clock", (), {"monotonic": staticmethod(lambda: next(clock, np.inf))}))
    res = jtotp.retime(paths, LIMITS, backend=jtotp.IpmBackend(workers=1), time_limit=600.0)
    assert np.all(res.status == jtotp.Status.OK), res.message
    by_ipm = np.array(["Newton steps" in m for m in res.message])
    k = int(by_ipm.sum())
    assert 0 < k < len(paths) and np.all(by_ipm[:k]), res.message  # the first call only
    assert all("the interior-point backend did not start this path" in m for m in res.message[k:]), res.message
    np.testing.assert_allclose(res.duration, best.duration, rtol=1e-8)


def test_a_batched_backend_without_a_deadline_is_refused():
    class Plain:
        batched = True

        def solve_batch(self, problems, duals=False):
            raise AssertionError("not called")

    with pytest.raises(ValueError, match="time_limit: the batched backend Plain takes no deadline"):
        jtotp.retime(np.array([[0.0, 0.0], [1.0, 1.0]]), LIMITS, backend=Plain(), time_limit=1.0)
