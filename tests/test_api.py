"""Public API: result fields, batch vs single path, sampled paths, asymmetric limits, errors at the boundary."""

import importlib

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.interpolate as si

import jtotp
from jtotp import constraints
from reference import chord, worst_ratios

LIM = jtotp.Limits(velocity=2.0, acceleration=10.0, jerk=1000.0)


def test_single_path_fields():
    wp = np.random.default_rng(0).uniform(-2, 2, (5, 3))
    res = jtotp.retime(wp, LIM, n_grid=60)
    assert res.status == jtotp.Status.OK and res.ok and isinstance(res.message, str)
    assert res.s.shape == (61,) and res.x.shape == (61,) and res.q.shape == (61, 3)
    assert res.jerk.shape == (59, 3) and res.jerk_start.shape == (3,) and res.jerk_end.shape == (2, 3)
    assert res.x[0] == 0 and res.x[-1] == 0 and res.t[0] == 0
    np.testing.assert_allclose(res.t[-1], res.duration)
    np.testing.assert_allclose(res.sdot**2, res.x)
    cs = si.CubicSpline(chord(wp), wp, axis=0)
    np.testing.assert_allclose(res.q, cs(res.s), atol=1e-12)
    np.testing.assert_allclose(res.qd, cs(res.s, 1) * res.sdot[:, None], atol=1e-10)


def test_batch_equals_single_paths():
    wps = np.random.default_rng(1).uniform(-2, 2, (4, 5, 3))
    batch = jtotp.retime(wps, LIM)
    assert batch.duration.shape == (4,) and batch.x.shape == (4, 101) and len(batch.message) == 4
    for b in range(4):
        one = jtotp.retime(wps[b], LIM)
        assert one.duration == batch.duration[b]
        np.testing.assert_array_equal(one.x, batch.x[b])
        assert batch[b].status == one.status


def test_sampled_path_gives_the_same_result():
    wp = np.random.default_rng(2).uniform(-2, 2, (5, 3))
    ref = jtotp.retime(wp, LIM)
    p = jtotp.sample_spline(jnp.asarray(wp), jnp.asarray(ref.s))
    res = jtotp.retime(jtotp.SampledPath(s=p.s, q=p.q, dq=p.dq, ddq=p.ddq), LIM)
    np.testing.assert_allclose(res.duration, ref.duration, rtol=1e-12)


def test_user_grid_and_knots():
    wp = np.random.default_rng(3).uniform(-2, 2, (4, 2))
    knots = np.array([0.0, 0.2, 0.7, 1.0])
    grid = np.sort(np.concatenate([[0.0, 1.0], np.random.default_rng(4).uniform(size=70)]))
    res = jtotp.retime(wp, LIM, knots=knots, grid=grid)
    assert res.ok
    ratios, _ = worst_ratios(wp, grid, res.x, v=2.0, a=10.0, j=1000.0, knots=knots)
    assert max(ratios.values()) <= 1 + 1e-9


def test_asymmetric_and_per_joint_limits():
    wp = np.random.default_rng(5).uniform(-0.5, 0.5, (6, 2))
    lim = jtotp.Limits(velocity=([-1.0, -2.0], [1.5, 2.5]), acceleration=([-4.0, -5.0], [6.0, 5.5]),
                       jerk=([-60.0, -50.0], [40.0, 70.0]))
    res = jtotp.retime(wp, lim)
    assert res.ok
    sym = jtotp.retime(wp, jtotp.Limits(velocity=[1.0, 2.0], acceleration=[4.0, 5.0], jerk=[40.0, 50.0]))
    assert res.duration <= sym.duration * (1 + 1e-9)  # the symmetric box lies inside the asymmetric one
    assert np.all(res.qd <= np.array([1.5, 2.5]) * (1 + 1e-9)) and np.all(res.qd >= -np.array([1.0, 2.0]) * (1 + 1e-9))
    assert np.all(res.qdd <= np.array([6.0, 5.5]) * (1 + 1e-9)) and np.all(res.qdd >= -np.array([4.0, 5.0]) * (1 + 1e-9))
    assert np.all(res.jerk <= np.array([40.0, 70.0]) * (1 + 1e-9)) and np.all(res.jerk >= -np.array([60.0, 50.0]) * (1 + 1e-9))


@pytest.mark.parametrize("backend", ["highs", "ipm"])
def test_per_path_limits_equal_single_path_solves(backend):
    """(B, dof) limit arrays give each path its own limits: the same times as one solve per path, and results
    whose per-path view carries that path's limits."""
    rng = np.random.default_rng(9)
    wps = rng.uniform(-0.5, 0.5, (3, 6, 7))  # 7 joints and N = 60, as in test_ipm.py: one IPM compilation
    f = rng.uniform(0.7, 1.3, (3, 7))
    lim = jtotp.Limits(velocity=1.5 * f, acceleration=(-5.0 * f[::-1], 6.0 * f), jerk=80.0)
    res = jtotp.retime(wps, lim, n_grid=60, backend=backend)
    assert np.all(res.ok), res.message
    for b in range(3):
        one = jtotp.retime(wps[b], jtotp.Limits(velocity=1.5 * f[b], acceleration=(-5.0 * f[::-1][b], 6.0 * f[b]),
                                                jerk=80.0), n_grid=60, backend="highs")
        np.testing.assert_allclose(res.duration[b], one.duration, rtol=1e-8)
        np.testing.assert_array_equal(res[b].limits.velocity, 1.5 * f[b])
        ratio = lambda r: r.check(500.0)["velocity"]["ratio"]  # the dense check reads the path's own limits
        assert np.isclose(ratio(res[b]), ratio(one), rtol=1e-6)
        # each path's own velocity and jerk limits, recomputed from scipy's spline, hold at every node
        worst, _ = worst_ratios(wps[b], res.s, res.x[b], v=1.5 * f[b], j=80.0)
        assert all(r <= 1 + 1e-6 for r in worst.values()), worst
    with pytest.raises(ValueError, match=r"\(3, 7\) for one row per path"):
        jtotp.retime(wps, jtotp.Limits(velocity=np.ones((4, 7))))
    with pytest.raises(ValueError, match="jax.vmap"):
        jtotp.motion_time(wps, lim, n_grid=60)


@pytest.mark.parametrize("backend", ["highs", "ipm"])
def test_a_joint_limited_in_some_paths_only(backend):
    """Per-path limits may leave a joint unlimited (inf) in some paths: those paths get the solves of their own
    limits (the batched rows carry infinite bounds there, which are no rows)."""
    wps = np.repeat(np.random.default_rng(4).uniform(-0.5, 0.5, (1, 6, 7)), 3, axis=0)  # one path, 3 limits
    jerk = np.full((3, 7), 80.0)
    jerk[0, 1::2], jerk[1, 3:], jerk[2] = 60.0, np.inf, np.inf
    res = jtotp.retime(wps, jtotp.Limits(velocity=1.5, acceleration=6.0, jerk=jerk), n_grid=60, backend=backend)
    assert np.all(res.ok), res.message
    for b in range(3):
        lim = jtotp.Limits(velocity=1.5, acceleration=6.0, jerk=None if b == 2 else jerk[b])
        one = jtotp.retime(wps[b], lim, n_grid=60, backend="highs")
        np.testing.assert_allclose(res.duration[b], one.duration, rtol=1e-8)
        # each path's own limits, recomputed from scipy's spline, hold at every node (inf: no limit)
        worst, _ = worst_ratios(wps[b], res.s, res.x[b], v=1.5, a=6.0, j=jerk[b])
        assert all(r <= 1 + 1e-6 for r in worst.values()), worst
    assert res.duration[0] > res.duration[1] > res.duration[2]  # fewer limits, faster


def test_jerk_none_is_the_jerk_free_optimum():
    wp = np.random.default_rng(6).uniform(-2, 2, (5, 3))
    free = jtotp.retime(wp, jtotp.Limits(velocity=2.0, acceleration=10.0))
    assert free.ok and free.duration <= jtotp.retime(wp, LIM).duration


def test_bad_path_in_batch_gets_a_status():
    wps = np.random.default_rng(7).uniform(-2, 2, (3, 5, 3))
    wps[1, 2, 0] = np.nan
    res = jtotp.retime(wps, LIM)
    assert list(res.status) == [jtotp.Status.OK, jtotp.Status.INVALID_INPUT, jtotp.Status.OK]
    assert "NaN" in res.message[1]
    np.testing.assert_array_equal(res.x[2], jtotp.retime(wps[2], LIM).x)


def test_zero_length_path():
    res = jtotp.retime(np.ones((4, 3)), LIM)
    assert res.ok and res.duration == 0 and np.all(res.x == 0)


@pytest.mark.parametrize("kwargs,words", [
    (dict(waypoints=np.zeros(5)), "waypoints"),
    (dict(waypoints=np.zeros((1, 3))), "at least 2"),
    (dict(waypoints=np.full((3, 2), np.nan)), "NaN"),
    (dict(n_grid=1), "n_grid"),
    (dict(grid=[0.0, 0.5, 0.4, 1.0]), "grid"),
    (dict(grid=[0.1, 0.5, 1.0]), "grid"),
    (dict(knots=[0.0, 0.6, 0.5, 1.0]), "knots"),
    (dict(knots=[0.0, 1.0]), "knots"),
    (dict(bc_type="periodic"), "bc_type"),
    (dict(limits=jtotp.Limits(velocity=-1.0)), "positive"),
    (dict(limits=jtotp.Limits(velocity=np.nan)), "NaN"),
    (dict(limits=jtotp.Limits(acceleration=[1.0, 2.0, 3.0, 4.0])), "shape"),
    (dict(limits=jtotp.Limits(jerk=(1.0, 2.0))), "lower < 0 < upper"),
    (dict(limits=jtotp.Limits()), "at least one"),
    (dict(limits={"velocity": 1.0}), "jtotp.Limits"),
])
def test_invalid_input_raises(kwargs, words):
    args = dict(waypoints=np.random.default_rng(8).uniform(-1, 1, (4, 3)), limits=LIM)
    args.update(kwargs)
    with pytest.raises(ValueError, match=words):
        jtotp.retime(**args)


def test_concatenate_shards_equals_the_batch():
    """`result.concatenate` of shards (with `Limits.take`'s rows of per-path limits) is the batch's result; limits
    that differ between parts become per-path rows."""
    import dataclasses

    from jtotp import limits as limits_mod
    from jtotp import result

    w = np.random.default_rng(1).uniform(-1, 1, (5, 4, 2))
    w[2, 1, 0] = np.nan
    lim = jtotp.Limits(velocity=np.linspace(1, 2, 5)[:, None] * np.ones(2), acceleration=(-3.0, 4.0), jerk=50.0)
    whole = jtotp.retime(w, lim, n_grid=20)
    res = result.concatenate([jtotp.retime(w[a:b], lim.take(slice(a, b)), n_grid=20) for a, b in ((0, 2), (2, 3), (3, 5))])
    for f in dataclasses.fields(whole):
        a, b = getattr(whole, f.name), getattr(res, f.name)
        if f.name in ("knots", "coeffs"):
            assert all(np.array_equal(x, y) for x, y in zip(a, b)) and len(a) == len(b)
        elif f.name == "limits":
            np.testing.assert_array_equal(b.velocity, a.velocity)
            assert b.acceleration == a.acceleration and b.jerk == a.jerk
        elif f.name == "message":
            assert a == b
        elif a is not None:
            np.testing.assert_array_equal(b, a)
    mixed = limits_mod.concatenate([jtotp.Limits(velocity=1.0, jerk=(-2.0, 3.0)), jtotp.Limits(velocity=2.0)], [1, 2], 2)
    np.testing.assert_array_equal(mixed.velocity, [[1, 1], [2, 2], [2, 2]])
    np.testing.assert_array_equal(mixed.jerk[0], [[-2, -2], [-np.inf, -np.inf], [-np.inf, -np.inf]])
    np.testing.assert_array_equal(mixed.jerk[1], [[3, 3], [np.inf, np.inf], [np.inf, np.inf]])


def test_backend_none_remembers_a_ready_ipm_and_skips_checks_while_compiling(monkeypatch):
    """backend=None's choice (`_WhenCompiled`) checks the IPM's cache once per kind of batch once it is ready, and
    not at all for a small batch while a compilation of this process runs (a check packs the rows: ms per call)."""
    mod = importlib.import_module("jtotp.retime")
    checks, ready = [], [False]
    monkeypatch.setattr(jtotp.IpmBackend, "ready", lambda self, p, tuned=False: checks.append(tuned) or ready[0])
    monkeypatch.setattr(jtotp.IpmBackend, "compile_in_background", lambda self, p: True)
    monkeypatch.setattr(mod, "_READY", set())
    running = [True]
    monkeypatch.setattr(mod._cache, "compiling", lambda: running[0])
    s = np.linspace(0.0, 1.0, 11)
    dq = np.ones((1, 11, 2))
    path = {"path": constraints.Affine(dq, np.zeros_like(dq), np.zeros_like(dq))}
    bounds = {k: np.full((1, 1, 2), 5.0) for k in ("velocity", "acceleration", "jerk")}
    lower = {k: -v for k, v in bounds.items()}
    problem = lambda kinds: constraints.problem(path, np.diff(s), lower, bounds, constraints.families(kinds))
    with_jerk, without = problem(("velocity", "acceleration", "jerk")), problem(("velocity", "acceleration"))
    choose = mod._WhenCompiled(small=True).choose
    assert isinstance(choose(with_jerk), jtotp.HighsBackend) and checks == []  # compiling: nothing to find yet
    running[0] = False
    assert isinstance(choose(with_jerk), jtotp.HighsBackend) and checks == [True]
    ready[0] = True
    assert isinstance(choose(with_jerk), jtotp.IpmBackend) and len(checks) == 2
    assert isinstance(choose(with_jerk), jtotp.IpmBackend) and len(checks) == 2  # remembered
    assert isinstance(choose(without), jtotp.IpmBackend) and len(checks) == 3  # another kind of batch
    assert isinstance(mod._WhenCompiled(small=False).choose(with_jerk), jtotp.IpmBackend) and checks[-1] is False


def test_the_default_backend_is_highs_under_disable_jit():
    """Under the user's jax.disable_jit() the IPM's loops would run op by op: backend=None takes HiGHS there, and
    the IPM's strategy (once compiled) outside it, for the same batch."""
    import jax
    from jtotp.backend import HighsBackend
    retime_module = importlib.import_module("jtotp.retime")
    n = retime_module.IPM_MIN_BATCH
    assert not isinstance(retime_module._backend(None, n), HighsBackend)
    with jax.disable_jit():
        assert isinstance(retime_module._backend(None, n), HighsBackend)
