"""retime(..., time_limit=seconds): paths still iterating at the deadline keep their best feasible iterate with
Status.TIME_LIMIT; checked against limits recomputed from scipy's spline (tests/reference.py)."""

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
    with pytest.raises(ValueError, match="time_limit needs backend='highs'"):
        jtotp.retime(w, LIMITS, time_limit=1.0, backend="ipm")
