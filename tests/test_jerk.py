"""Jerk-limited retiming: independent limit checks, activity of the jerk rows, SLSQP, monotonicity."""

import numpy as np
import pytest

import jtotp
from reference import slsqp_time, worst_ratios

V, A = 2.0, 10.0


@pytest.fixture(scope="module")
def cases():
    rng = np.random.default_rng(11)
    out = {}
    for scale in (2.0, 0.2):
        wps = rng.uniform(-scale, scale, (8, 5, 7))
        free = jtotp.retime(wps, jtotp.Limits(velocity=V, acceleration=A))
        out[scale] = (wps, free, {j: jtotp.retime(wps, jtotp.Limits(velocity=V, acceleration=A, jerk=j))
                                  for j in (100.0, 1000.0, 10000.0)})
    return out


@pytest.mark.parametrize("scale", [2.0, 0.2])
@pytest.mark.parametrize("jerk", [100.0, 1000.0, 10000.0])
def test_limits_hold_at_every_node(cases, scale, jerk):
    wps, free, by_jerk = cases[scale]
    res = by_jerk[jerk]
    assert np.all(res.ok), res.message
    for b in range(len(wps)):
        ratios, _ = worst_ratios(wps[b], res.s, res.x[b], v=V, a=A, j=jerk)
        assert max(ratios.values()) <= 1 + 1e-9, ratios
        assert res.duration[b] >= free.duration[b] * (1 - 1e-9)


# At N = 100 the discrete jerk of the jerk-free optimum is below 1000 for waypoints in [-2, 2] and below 10000 for
# [-0.2, 0.2] (measured: 12-34% and 11-28% of the limit), so those limits cannot bind; these are the cases that do.
BINDING = [(2.0, 100.0), (0.2, 100.0), (0.2, 1000.0)]


@pytest.mark.parametrize("scale,jerk", BINDING)
def test_jerk_rows_bind(cases, scale, jerk):
    wps, free, by_jerk = cases[scale]
    res = by_jerk[jerk]
    for b in range(len(wps)):
        ratios, _ = worst_ratios(wps[b], res.s, res.x[b], j=jerk)
        assert ratios["jerk"] >= 1 - 1e-6 or ratios["ramps"] >= 1 - 1e-6, ratios
        assert res.duration[b] > free.duration[b] * (1 + 1e-6)


def test_time_does_not_grow_with_the_jerk_limit(cases):
    for scale in (2.0, 0.2):
        _, _, by_jerk = cases[scale]
        d = np.stack([by_jerk[j].duration for j in (100.0, 1000.0, 10000.0)])
        assert np.all(np.diff(d, axis=0) <= 1e-6 * d[1:])


@pytest.mark.parametrize("scale,jerk", [(2.0, 100.0), (0.2, 100.0), (0.2, 1000.0)])
def test_matches_slsqp_from_two_starts(scale, jerk):
    rng = np.random.default_rng(13)
    wps = rng.uniform(-scale, scale, (3, 5, 7))[:2]  # two paths from each of two starts (CI time)
    lim = jtotp.Limits(velocity=V, acceleration=A, jerk=jerk)
    res = jtotp.retime(wps, lim, n_grid=50)
    free = jtotp.retime(wps, lim.replace(jerk=None), n_grid=50)
    for b in range(len(wps)):
        # SLSQP's starts rounded: the reference must not depend on the last bits of jtotp's profile
        for z0 in (np.round(0.5 * free.sdot[b, 1:-1], 6), np.full(49, 0.05)):
            t_ref, _, worst = slsqp_time(wps[b], res.s, V, A, jerk, z0=z0)
            assert worst >= -1e-9
            assert abs(res.duration[b] - t_ref) <= 1e-6 * t_ref


def test_both_sides_limit_the_jerk_of_the_accelerations_from_the_left():
    """jerk_sides="both" adds the rows of qdd_k^- = q''_k x_k + q'_k u_{k-1} (itself and its jerk): checked at every node from scipy's
    spline; the paper's rows alone leave that jerk free (so the check can fail), and the extra rows cost time."""
    from reference import kinematics, spline_derivatives

    wps = np.random.default_rng(4).uniform(-0.5, 0.5, (4, 12, 3))
    limits = jtotp.Limits(velocity=1.0, acceleration=5.0, jerk=50.0)
    fwd = jtotp.retime(wps, limits, n_grid=150)
    both = jtotp.retime(wps, limits, n_grid=150, jerk_sides="both")
    assert np.all(fwd.ok) and np.all(both.ok), both.message
    worst_fwd = 0.0
    for b in range(len(wps)):
        _, dq, ddq = spline_derivatives(wps[b], both.s)
        k = kinematics(dq, ddq, both.s, both.x[b], levelled=True)  # the end segments at their level
        assert np.max(np.abs(k["jerk"])) / 50.0 <= 1 + 1e-6 and np.max(np.abs(k["jerk_left"])) / 50.0 <= 1 + 1e-6
        assert np.max(np.abs(k["qdd"])) / 5.0 <= 1 + 1e-6 and np.max(np.abs(k["qd"])) <= 1 + 1e-6
        assert np.max(np.abs(k["qdd_left"])) / 5.0 <= 1 + 1e-6  # each segment's far end too
        worst_fwd = max(worst_fwd, np.max(np.abs(kinematics(dq, ddq, fwd.s, fwd.x[b])["jerk_left"])) / 50.0)
    assert worst_fwd > 1.05
    assert np.all(both.duration >= fwd.duration * (1 - 1e-9))
    with pytest.raises(ValueError, match="jerk_sides"):
        jtotp.retime(wps[0], limits, jerk_sides="left")


def test_the_cut_skip_adds_fewer_rows_and_keeps_the_optimum(monkeypatch):
    """slp.CUT_SKIP: a new tangent cut of dt_k only where the cut model is below dt_k by more than CUT_SKIP * tol
    of it. Against cuts wherever the model is below (CUT_SKIP = 0): fewer cut rows reach HiGHS, and the same
    motion times within the stopping gap, every path converged."""
    from jtotp import slp
    wps = np.random.default_rng(7).uniform(-1, 1, (3, 6, 4))
    limits = jtotp.Limits(velocity=V, acceleration=A, jerk=200.0)
    rows, cut_rows = [], slp._cut_rows

    def counted(cut, *args):
        rows[-1] += int(np.isfinite(cut[0]).sum())
        return cut_rows(cut, *args)

    monkeypatch.setattr(slp, "_cut_rows", counted)
    out = []
    for skip in (slp.CUT_SKIP, 0.0):
        monkeypatch.setattr(slp, "CUT_SKIP", skip)
        rows.append(0)
        out.append(jtotp.retime(wps, limits, backend="highs", workers=1))
    assert all(np.all(r.ok) for r in out) and np.all(out[0].iterations > 2), [r.message for r in out]
    assert 0 < rows[0] < rows[1], rows
    np.testing.assert_allclose(out[0].duration, out[1].duration, rtol=1e-8)
