"""Jerk-free retiming against toppra (same spline, same grid) and an independent SLSQP solve."""

import numpy as np
import pytest
import toppra
import toppra.algorithm as ta
import toppra.constraint as tc

import jtotp
from reference import chord, slsqp_time, worst_ratios

V, A = 2.0, 10.0


def toppra_time(wp, s, scheme):
    path = toppra.SplineInterpolator(chord(wp), wp)
    dof = wp.shape[1]
    cons = [tc.JointVelocityConstraint(np.tile([[-V, V]], (dof, 1))),
            tc.JointAccelerationConstraint(np.tile([[-A, A]], (dof, 1)), discretization_scheme=scheme)]
    sd = ta.TOPPRA(cons, path, gridpoints=s, solver_wrapper="seidel").compute_parameterization(0, 0)[1]
    return float(np.sum(2 * np.diff(s) / (sd[:-1] + sd[1:])))


@pytest.mark.parametrize("n_grid", [100, 400])
def test_never_slower_than_toppra_interpolation(n_grid):
    rng = np.random.default_rng(n_grid)
    wps = rng.uniform(-2, 2, (20, 5, 7))
    res = jtotp.retime(wps, jtotp.Limits(velocity=V, acceleration=A), n_grid=n_grid)
    assert np.all(res.ok), res.message
    colloc = []
    for b in range(len(wps)):
        t_interp = toppra_time(wps[b], res.s, tc.DiscretizationType.Interpolation)
        # toppra's profiles exceed its own rows by up to 5e-7, hence the 1e-6 slack
        assert res.duration[b] <= t_interp * (1 + 1e-6)
        ratios, _ = worst_ratios(wps[b], res.s, res.x[b], v=V, a=A)
        assert max(ratios.values()) <= 1 + 1e-9, ratios
        colloc.append(toppra_time(wps[b], res.s, tc.DiscretizationType.Collocation) / res.duration[b] - 1)
    print(f"N={n_grid}: toppra Collocation T / jtotp T - 1 in [{min(colloc):.2e}, {max(colloc):.2e}]")


@pytest.mark.parametrize("scale", [2.0, 0.2])
def test_matches_slsqp_optimum(scale):
    rng = np.random.default_rng(7)
    wps = rng.uniform(-scale, scale, (4, 5, 7))
    res = jtotp.retime(wps, jtotp.Limits(velocity=V, acceleration=A), n_grid=50)
    for b in range(len(wps)):
        t_ref, _, worst = slsqp_time(wps[b], res.s, V, A, z0=np.full(49, 0.05))
        assert worst >= -1e-9  # SLSQP's own success flag is unreliable: check its constraints instead
        assert abs(res.duration[b] - t_ref) <= 1e-6 * t_ref


@pytest.mark.parametrize("backend", ["highs", "ipm"])
def test_an_acceleration_limit_alone_on_a_path_that_turns(backend):
    """No velocity limit, so no cap on x is finite, and the path turns back (q' = 0 inside it), where the first LP's
    vertex rests: the SLP moves into the interior there, towards a uniform profile, which was infinite (a NaN,
    SOLVER_ERROR). Against the SLSQP solve of the same discrete problem (the paper's rows, `jerk_sides="forward"`)."""
    wp = np.array([[0.0], [0.5], [1.2], [0.8]])
    res = jtotp.retime(wp, jtotp.Limits(acceleration=3.0), n_grid=30, backend=backend)
    assert res.ok, res.message
    ratios, _ = worst_ratios(wp, res.s, res.x, a=3.0)
    assert ratios["acceleration"] <= 1 + 1e-9
    t_ref, _, worst = slsqp_time(wp, res.s, np.inf, 3.0, z0=np.full(29, 0.3))
    assert worst >= -1e-9
    assert abs(res.duration - t_ref) <= 1e-9 * t_ref
