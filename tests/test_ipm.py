"""The batched interior-point backend against the HiGHS backend: the same motion times (1e-7), the same
independent node checks, the same statuses on infeasible inputs, and the same gradients."""

import importlib.resources
import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import jtotp
from jtotp.examples import example_paths
from reference import joint_torques, worst_ratios

# The kinematic tests share one grid size (N = 60) and 7 joints: the IPM compiles once per row shape.
KIN = [jtotp.Limits(velocity=2.0, acceleration=10.0),
       jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=100.0),
       jtotp.Limits(velocity=(np.full(7, -1.5), np.full(7, 2.0)), acceleration=(np.full(7, -8.0), np.full(7, 10.0)),
                    jerk=1000.0)]


@pytest.mark.parametrize("limits", KIN, ids=["jerk-free", "jerk 100", "asymmetric, jerk 1000"])
def test_same_times_and_limits_hold_at_every_node(limits):
    wps = np.random.default_rng(5).uniform(-2, 2, (12, 5, 7))
    h = jtotp.retime(wps, limits, n_grid=60)
    p = jtotp.retime(wps, limits, n_grid=60, backend="ipm")
    assert np.all(h.ok) and np.all(p.ok), p.message
    np.testing.assert_allclose(p.duration, h.duration, rtol=1e-7)
    bound = lambda v: v if isinstance(v, tuple) else (-v, v)
    (v_lo, v_hi), (a_lo, a_hi) = bound(limits.velocity), bound(limits.acceleration)
    for b in range(len(wps)):  # each side of each limit, recomputed from scipy's spline, holds at every node
        worst, k = worst_ratios(wps[b], p.s, p.x[b], j=limits.jerk)
        assert all(r <= 1 + 1e-6 for r in worst.values()), worst
        for value, lo, hi in ((k["qd"], v_lo, v_hi), (k["qdd"], a_lo, a_hi)):
            assert np.all(value <= hi * (1 + 1e-6)) and np.all(value >= lo * (1 + 1e-6))


def test_same_times_with_the_bundled_robot():
    robot = jtotp.Robot.default()
    model = mujoco.MjModel.from_xml_path(str(importlib.resources.files("jtotp").joinpath("data/panda.xml")))
    paths = example_paths()[:8]
    torque = np.asarray(robot.limits.torque)
    cases = [(robot.limits.replace(jerk=None, torque_rate=None), "forward"), (robot.limits, "forward"),
             (robot.limits, "both")]  # "both": the jerk and torque-rate rows from the left too
    for limits, sides in cases:
        h = jtotp.retime(paths, limits, robot=robot, jerk_sides=sides)
        p = jtotp.retime(paths, limits, robot=robot, backend=jtotp.IpmBackend(), jerk_sides=sides)
        assert np.all(h.ok) and np.all(p.ok), p.message
        np.testing.assert_allclose(p.duration, h.duration, rtol=1e-7)
        for b in range(len(paths)):  # torques recomputed with MuJoCo C hold at every node
            tau = joint_torques(model, paths[b], p.s, p.x[b], robot.qpos_index, robot.dof_index,
                                levelled=sides == "both")  # the end segments at their level
            assert np.max(np.abs(tau) / torque) <= 1 + 1e-6


def test_lazy_rows_give_the_full_problems_solution():
    """Few rows per node in the Newton systems give the times and gradients of the solve with all rows."""
    jax.config.update("jax_enable_x64", True)
    wps = np.random.default_rng(7).uniform(-2, 2, (6, 5, 7))
    limits = KIN[2].replace(jerk=100.0)
    backends = [jtotp.IpmBackend(rows_per_node=k) for k in (0, 1, jtotp.IpmBackend().rows_per_node)]
    full, *lazy = [jtotp.retime(wps, limits, n_grid=60, backend=b) for b in backends]
    for r in [full] + lazy:
        assert np.all(r.ok), r.message
        np.testing.assert_allclose(r.duration, full.duration, rtol=1e-8)
    for b in range(len(wps)):  # the lazy solve's limits, recomputed from scipy's spline, hold at every node
        worst, _ = worst_ratios(wps[b], lazy[1].s, lazy[1].x[b], v=2.0, a=10.0, j=100.0)
        assert all(r <= 1 + 1e-6 for r in worst.values()), worst


def test_paths_whose_reduced_problems_do_not_settle_are_solved_with_every_row(monkeypatch):
    """With acceleration and jerk rows, one row per node is too few for some paths: those paths are solved again
    with all rows, and end as the HiGHS backend's (the rows of the test above: its compilations)."""
    limits = KIN[2].replace(jerk=100.0)
    calls = []
    run = jtotp.IpmBackend._run

    def spy(self, arrays, rows_per_node):
        out = run(self, arrays, rows_per_node)
        calls.append((rows_per_node, len(arrays["delta"]), int(out["ok"].sum())))
        return out

    monkeypatch.setattr(jtotp.IpmBackend, "_run", spy)
    wps = np.random.default_rng(7).uniform(-2, 2, (12, 5, 7))
    p = jtotp.retime(wps, limits, n_grid=60, backend=jtotp.IpmBackend(rows_per_node=1))
    h = jtotp.retime(wps, limits, n_grid=60)
    assert calls[0][0] == 1 and calls[0][2] < len(wps) and calls[1][0] == 0  # the retry ran, with all rows
    assert calls[1][1] == len(wps) - calls[0][2]  # for the paths that did not settle only
    assert np.all(p.ok), p.message
    np.testing.assert_allclose(p.duration, h.duration, rtol=1e-7)


def test_paths_the_ipm_does_not_converge_on_are_solved_by_highs():
    """A step budget too small for the barrier method: each path ends at its cap (MAX_ITER), and retime solves it
    again with HiGHS, so the batch ends as HiGHS's, each message saying why."""
    limits = KIN[2].replace(jerk=100.0)
    wps = np.random.default_rng(7).uniform(-2, 2, (3, 5, 7))
    p = jtotp.retime(wps, limits, n_grid=60, backend=jtotp.IpmBackend(newton=2, outer=1))
    h = jtotp.retime(wps, limits, n_grid=60, backend="highs")
    assert np.all(p.ok), p.message
    np.testing.assert_allclose(p.duration, h.duration, rtol=1e-9)
    assert all("the interior-point backend did not converge within its step budget" in m for m in p.message)


def test_statuses_agree_on_bad_and_infeasible_inputs():
    robot = jtotp.Robot.default()
    paths = example_paths()[:3].copy()
    paths[1, 2, 0] = np.nan
    weak = robot.limits.replace(torque=0.05 * np.asarray(robot.limits.torque))  # cannot hold against gravity
    for limits in (robot.limits, weak):
        h = jtotp.retime(paths, limits, robot=robot)
        p = jtotp.retime(paths, limits, robot=robot, backend="ipm")
        np.testing.assert_array_equal(p.status, h.status)
        for msg in np.asarray(p.message)[p.status == jtotp.Status.INFEASIBLE]:
            assert re.search(r"at node \d+ \(s = [0-9.]+\): gravity torque .* at joint 'joint\d' exceeds its torque limit", msg), msg


def test_gradients_agree():
    jax.config.update("jax_enable_x64", True)
    wps = jnp.asarray(np.random.default_rng(2).uniform(-1, 1, (3, 4, 7)))
    limits = jtotp.Limits(velocity=1.5, acceleration=6.0, jerk=80.0)
    f = lambda w, backend: jtotp.motion_time(w, limits, n_grid=60, backend=backend).sum()
    gh = jax.grad(f)(wps, "highs")
    if jax.default_backend() == "cpu":  # the IPM inside motion_time's host callback could hang XLA's CPU runtime
        with pytest.raises(ValueError, match="under jit or vmap on a CPU solves with HiGHS"):
            jax.jit(jax.grad(f), static_argnums=1)(wps, "ipm")
    gp = jax.grad(f)(wps, "ipm")  # under jax.grad alone: solved directly, on a CPU too
    np.testing.assert_allclose(gp, gh, atol=1e-5 * float(jnp.abs(gh).max()))
    # and against central differences of the optimum (HiGHS, solved tightly): the IPM's own reference
    d = jnp.asarray(np.random.default_rng(3).normal(size=wps.shape))
    T = lambda w: jtotp.motion_time(w, limits, n_grid=60, tol=1e-11, backend="highs")
    fd = (T(wps + 1e-5 * d) - T(wps - 1e-5 * d)) / 2e-5
    rel = np.abs(np.sum(gp * d, axis=(1, 2)) - fd) / np.abs(fd)
    assert np.median(rel) <= 1e-4 and rel.max() <= 1e-2, rel


def test_unknown_backend_is_an_error():
    with pytest.raises(ValueError, match="backend"):
        jtotp.retime(np.zeros((2, 2)) + [[0, 0], [1, 1]], KIN[0], backend="gurobi")


@pytest.fixture(scope="module")
def chunk_case():
    """Five bundled paths with the data sheet's limits (the rows of `test_same_times_with_the_bundled_robot`: one
    compilation less), one of them infeasible, and their solves one path per chunk (what BATCHED does not change:
    a chunk of one path never waits for others), computed once for both cases below."""
    robot = jtotp.Robot.default()
    paths = example_paths()[:5]
    # path 2's own torque limit holds the robot at its ends but not at some node between (found by the method)
    q = np.asarray(jtotp.sample_spline(jnp.asarray(paths[2]), jnp.linspace(0.0, 1.0, 101)).q)
    g = np.abs(robot.coefficients(q, np.zeros_like(q), np.zeros_like(q))[2])  # gravity torques (N+1, dof)
    j = int(np.argmax(g[1:-1].max(axis=0) - g[[0, -1]].max(axis=0)))
    assert g[1:-1, j].max() > 1.1 * g[[0, -1], j].max()
    torque = np.tile(np.asarray(robot.limits.torque), (5, 1))
    torque[2, j] = 0.5 * (g[[0, -1], j].max() + g[1:-1, j].max())
    limits = robot.limits.replace(torque=torque)
    one = jtotp.retime(paths, limits, robot=robot, backend=jtotp.IpmBackend())
    assert np.sum(one.ok) == 4 and one.status[2] == jtotp.Status.INFEASIBLE, one.message
    assert f"at joint 'joint{j + 1}' exceeds its torque limit" in one.message[2] and "at node" in one.message[2]
    return robot, paths, limits, torque, one


@pytest.mark.parametrize("batched", [0.0, 0.5])
def test_vmapped_chunks_give_the_per_path_results(monkeypatch, request, chunk_case, batched):
    """The accelerator's way (paths vmapped in chunks, each path's phases flattened into one loop) gives what
    one path per call gives: the same times, Newton steps and statuses, with an infeasible path in the chunk;
    whether the paths move on as soon as one subproblem ends or wait, frozen, for half of them."""
    robot, paths, limits, torque, one = chunk_case
    monkeypatch.setattr(jtotp.ipm, "BATCHED", batched)
    jtotp.ipm._solve.clear_cache()  # BATCHED is read when tracing
    request.addfinalizer(jtotp.ipm._solve.clear_cache)
    chunked = jtotp.retime(paths, limits, robot=robot, backend=jtotp.IpmBackend(chunk=5))
    np.testing.assert_array_equal(chunked.status, one.status)
    np.testing.assert_array_equal(chunked.iterations, one.iterations)
    np.testing.assert_allclose(chunked.duration, one.duration, rtol=1e-10)
    model = mujoco.MjModel.from_xml_path(str(importlib.resources.files("jtotp").joinpath("data/panda.xml")))
    for b in np.flatnonzero(chunked.ok):  # torques recomputed with MuJoCo C hold at every node
        tau = joint_torques(model, paths[b], chunked.s, chunked.x[b], robot.qpos_index, robot.dof_index)
        assert np.max(np.abs(tau) / torque[b]) <= 1 + 1e-6


def test_the_ipm_kernels_equal_their_plain_forms():
    """The CPU-friendly forms inside a Newton step and a subproblem's opening give what the plain ones give: the
    lazy rows' selection as `lax.top_k` orders them (ties and rows without sides included), the barrier's sum of
    logs, and the interior start as the full ladder of uniform profiles (every rung checked)."""
    from jtotp import ipm

    rng = np.random.default_rng(3)
    n1 = 41
    G = jnp.asarray(rng.normal(size=(3, 12, n1)))
    G = G.at[:, 5].set(G[:, 2]).at[:, 6].set(G[:, 2])  # ties
    lo, hi = jnp.asarray(-rng.uniform(0.5, 2, (12, n1))), jnp.asarray(rng.uniform(0.5, 2, (12, n1)))
    lo, hi = lo.at[5:7].set(lo[2]).at[8].set(-jnp.inf), hi.at[5:7].set(hi[2]).at[8].set(jnp.inf)
    x = jnp.asarray(rng.uniform(0, 1, n1))
    r = ipm._relative_slack(G[:, :-1], lo[:-1], hi[:-1], x)
    for k in (1, 4, 11):
        np.testing.assert_array_equal(ipm._select(G, lo, hi, x, k), jax.lax.top_k(-r.T, k)[1].T)

    v = jnp.asarray(10.0 ** rng.uniform(-300, 300, (2, 12, n1)))
    live = jnp.asarray(rng.uniform(size=v.shape) < 0.8)
    total, bound = ipm._log_total(v, live)
    logs = np.where(live, np.log(v), 0.0)
    np.testing.assert_allclose(total, logs.sum(), rtol=1e-12)
    assert np.abs(logs).sum() <= bound <= np.abs(logs).sum() + np.log(2) * live.sum()

    robot = jtotp.Robot.default()
    wps = example_paths()[:3]
    cases = [robot.limits.replace(jerk=None, torque_rate=None), robot.limits.replace(torque_rate=None, jerk=1000.0)]
    interior_start = jax.jit(ipm._interior_start)  # one compilation per row shape, not op-by-op dispatch
    for limits in cases:
        res = jtotp.retime(wps, limits, robot=robot, n_grid=40)
        assert np.all(res.ok), res.message
        for b in range(len(wps)):
            a = {k: jnp.asarray(v[0]) for k, v in ipm.pack(_problem_of(wps, limits, robot, b)).arrays.items()}
            xmin = ipm._xmin(a)
            xbar = jnp.asarray(res.x[b])
            for G, lo, hi in (ipm._rows(a, None, False, xmin), ipm._rows(a, xbar, True, xmin)):
                for bases in (jnp.zeros((2, len(xbar))), jnp.stack([xbar, 0.5 * xbar]), jnp.stack([2 * xbar, 9 * xbar])):
                    for lifted in (None, 0.5 * xbar[None], jnp.stack([2 * xbar, 9 * xbar])):
                        got, found = interior_start(bases, G, lo, hi, a, xmin, lifted)
                        want = _ladder_start(bases, G, lo, hi, a, xmin, lifted)
                        assert bool(found) == (want is not None)
                        np.testing.assert_allclose(got, want, rtol=1e-13, atol=0)  # jit: rounding


def test_the_line_search_is_the_exact_minimiser_of_the_time():
    """The IPM's line search (Newton on the slope in a bracket) against scipy's bounded scalar minimiser of the true
    time along [xbar, xnew], on random profiles: interior minima, and both ends."""
    from scipy.optimize import minimize_scalar

    from jtotp import ipm

    rng = np.random.default_rng(5)
    delta = np.full(60, 1 / 60)
    total = lambda x: np.sum(2 * delta / (np.sqrt(x[:-1]) + np.sqrt(x[1:])))  # the true time, in numpy
    line_search = jax.jit(ipm._line_search)
    ends = set()
    for _ in range(40):
        xbar = np.concatenate([[0], rng.uniform(0.01, 2, 59) ** rng.uniform(1, 4), [0]])
        xnew = np.concatenate([[0], xbar[1:-1] * np.exp(rng.normal(rng.uniform(-0.5, 0.5), rng.uniform(0.01, 2), 59)), [0]])
        got = np.asarray(line_search(jnp.asarray(xbar), jnp.asarray(xnew), jnp.asarray(delta)))
        ref = minimize_scalar(lambda al: total(xbar + al * (xnew - xbar)), bounds=(0, 1), method="bounded",
                              options=dict(xatol=1e-12))
        alpha = np.max(np.abs(got - xbar)) / np.max(np.abs(xnew - xbar))
        ends.add(0 if alpha < 1e-9 else 1 if alpha > 1 - 1e-9 else 0.5)
        assert total(got) <= ref.fun * (1 + 1e-13)
        np.testing.assert_allclose(alpha, ref.x, atol=1e-5)  # the time is flat at its minimum
    assert ends == {0, 0.5, 1}  # every case was met


def _problem_of(wps, limits, robot, b):
    from jtotp import constraints, samples
    from jtotp.limits import normalise

    batch, _ = samples.sample(wps, None, 40, None, "not-a-knot", robot, True)
    bounds = normalise(limits, wps.shape[-1])
    return constraints.batch_problems(batch, [b], bounds, constraints.time_unit(batch, bounds), True)  # batched: path b alone


def _ladder_start(bases, G, lo, hi, a, xmin, lifted=None):
    """The fastest strictly interior candidate of theta * base and of every rung 0.5^j (j = 1..39) of the uniform
    profile, checked one by one in numpy; with `lifted`, max(profile, rung) for the first rung inside and the
    next join the bases, scaled into the rows where they leave them (or dropped, see `ipm._interior_start`)."""
    from jtotp import ipm

    cap, n1, delta = np.asarray(a["cap"]), bases.shape[1], np.asarray(a["delta"])
    G, lo, hi, xmin = (np.asarray(v) for v in (G, lo, hi, xmin))
    inner = (np.arange(n1) > 0) & (np.arange(n1) < n1 - 1)
    low = np.min(np.where(inner, cap, np.inf))
    uniform = np.where(inner, low if np.isfinite(low) else 1.0, 0.0)

    def apply(x):  # the row values: row set j at node c is G[:, j, c] . (x_{c-1}, x_c, x_{c+1})
        nb = np.stack([np.concatenate([[0.0], x[:-1]]), x, np.concatenate([x[1:], [0.0]])])
        return G[0] * nb[0] + G[1] * nb[1] + G[2] * nb[2]

    def inside(c):
        gx = apply(c)
        return np.all(np.where(np.isfinite(hi), hi - gx > 0, True) & np.where(np.isfinite(lo), gx - lo > 0, True))

    def fitted(base):  # the largest multiple c of base with lo < c G base < hi (lo < 0 < hi) where below 1
        gb = apply(base)
        with np.errstate(divide="ignore", invalid="ignore"):
            c = np.min(np.where(gb > 0, hi / gb, np.where(gb < 0, lo / gb, np.inf)))
        return base if c >= 1 else c * base if c >= ipm.FIT_MIN else 0 * base

    bases = [np.asarray(base) for base in bases]
    if lifted is not None:
        j = next(j for j in range(1, 40) if inside(0.5**j * uniform))
        bases += [fitted(np.maximum(np.asarray(p), 0.5**i * uniform)) for i in (j, j + 1) for p in lifted]
    cands = [t * base for t in (0.99, 0.9, 0.5) for base in bases] + [0.5**j * uniform for j in range(1, 40)]
    best, best_t = None, np.inf
    for c in cands:
        c = np.where(inner, np.maximum(c, 1.5 * np.asarray(xmin)), 0.0)
        t = np.sum(2 * delta / (np.sqrt(c[:-1]) + np.sqrt(c[1:])))
        if inside(c) and t < best_t:
            best, best_t = c, t
    return best


@pytest.mark.parametrize("limits", [jtotp.Limits(velocity=2.0, acceleration=10.0),
                                    jtotp.Limits(velocity=(-1.0, 3.0), acceleration=(-4.0, 10.0))],
                         ids=["symmetric", "asymmetric"])
def test_the_jerk_free_estimate_is_the_lp_optimum_on_a_straight_line(limits):
    """On a straight line (q' constant, q'' = 0) every row is monotone in (x_k, x_{k+1}), so TOPP-RA's greedy
    profile is the jerk-free LP's optimum (HiGHS); on the bundled robot's curved paths it is not (see `reach`)."""
    from jtotp import ipm, reach, slp

    wps = np.linspace([0.0, 0.5], [1.2, -0.3], 5)[None]  # collinear: the spline is the line
    p = _problem_of(wps, limits, None, 0)
    want = slp.solve(p.take(0), jtotp.HighsBackend()).x
    a = {k: jnp.asarray(v[0]) for k, v in ipm.pack(p).arrays.items()}
    got = reach.jerk_free_estimate(a["a2"], a["lo2"], a["hi2"], a["cap"], ipm._xmin(a))
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("n", [3, 4, 5, 8, 41, 101, 130])
def test_block_cyclic_reduction_solves_the_banded_systems(n):
    """The accelerator's solver of the Newton systems (block cyclic reduction, parallel in the nodes) gives the
    banded Cholesky's solution, also unrolled, on well and badly conditioned pentadiagonal matrices (the residual
    within rounding of that of the Cholesky factorisation)."""
    from jtotp import ipm

    rng = np.random.default_rng(n)
    for spread in (0.0, 4.0, 10.0):  # diagonal scales 10^+-spread: conditioning up to about 1e20
        w = 10.0 ** rng.uniform(-spread, spread, n)
        L = np.diag(w) @ (np.eye(n) + np.diag(rng.uniform(-1, 1, n - 1), -1) + np.diag(rng.uniform(-1, 1, n - 2), -2))
        H = L @ L.T + np.eye(n) * (1.0 if spread == 0 else 0.0)
        d, o1, o2, r = (jnp.asarray(v) for v in (np.diag(H).copy(), np.diag(H, 1).copy(), np.diag(H, 2).copy(),
                                                 rng.normal(size=n)))
        band = ipm._band_apply(ipm._band_factor(d, o1, o2, r)[0], r)
        unrolled = ipm._band_apply(ipm._band_factor(d, o1, o2, r, 8)[0], r, 8)
        np.testing.assert_array_equal(unrolled, band)  # the same arithmetic
        cr = ipm._cr_band_solve(d, o1, o2, r)
        residual = lambda x: np.linalg.norm(H @ np.asarray(x) - r) / (np.linalg.norm(H) * np.linalg.norm(x))
        assert residual(cr) <= max(10 * residual(band), 1e-15), (residual(cr), residual(band))
        if spread == 0:
            np.testing.assert_allclose(cr, band, rtol=1e-12, atol=1e-12 * np.max(np.abs(band)))


def test_the_device_packing_equals_the_numpy_packing():
    """`pack` on an accelerator (the families moved as they are, rearranged there) gives numpy's arrays exactly."""
    from jtotp import ipm

    from jtotp import constraints, samples
    robot, wps = jtotp.Robot.default(), example_paths()[:4]
    bounds = jtotp.limits.normalise(robot.limits.replace(jerk=100.0), wps.shape[-1])  # torque rate too
    batch, _ = samples.sample(wps, None, 40, None, "not-a-knot", robot, True)
    p = constraints.batch_problems(batch, np.arange(len(wps)), bounds, constraints.time_unit(batch, bounds), True)
    host, device = ipm.pack(p, device=False), ipm.pack(p, device=True)
    assert host.layout == device.layout and host.arrays.keys() == device.arrays.keys()
    for k, v in host.arrays.items():
        np.testing.assert_array_equal(np.asarray(device.arrays[k]), v, err_msg=k)


def test_the_accelerator_options_give_the_per_path_results(chunk_case):
    """The accelerator's defaults run on a CPU (a vmapped chunk, block cyclic reduction) give the CPU path's
    statuses and times. (Unrolled scans: `test_the_ipm_kernels_equal_their_plain_forms`; shares:
    `test_vmapped_chunks_give_the_per_path_results`; the device packing: `test_the_device_packing_equals_the_numpy_packing`.)"""
    robot, paths, limits, torque, one = chunk_case
    got = jtotp.retime(paths, limits, robot=robot, backend=jtotp.IpmBackend(chunk=5, solver="cr"))
    np.testing.assert_array_equal(got.status, one.status)
    np.testing.assert_allclose(got.duration, one.duration, rtol=1e-10)


def test_one_sided_jerk_limits_hold_in_both_backends():
    """A jerk limit on one side only, (-inf, 40), bounds that side at every node, recomputed from scipy's spline,
    where it binds, with HiGHS and the IPM alike. Both once exceeded it up to 4.6x: HiGHS got the free side's row
    with an infinite coefficient and dropped the row, the IPM's test of the true rows scaled each row by
    max(|lower|, |upper|) = inf and skipped it."""
    wps = np.random.default_rng(31).uniform(-2, 2, (8, 5, 7))
    limits = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=(np.full(7, -np.inf), np.full(7, 40.0)))
    results = {b: jtotp.retime(wps, limits, n_grid=60, backend=b) for b in ("highs", "ipm")}
    for res in results.values():
        assert np.all(res.ok), res.message
        for b in range(len(wps)):
            worst, k = worst_ratios(wps[b], res.s, res.x[b], j=limits.jerk)
            assert 1 - 1e-3 <= worst["jerk"] <= 1 + 1e-6 and worst["ramps"] <= 1 + 1e-6, (b, worst)
            assert np.min(k["jerk"]) < -40.0  # the other side is free
    np.testing.assert_allclose(results["ipm"].duration, results["highs"].duration, rtol=1e-7)
