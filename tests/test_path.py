import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.interpolate as si

import jtotp
from jtotp.path import sample_spline


@pytest.mark.parametrize("bc_type", ["not-a-knot", "natural", "clamped"])
@pytest.mark.parametrize("w", [2, 3, 4, 7, 12])
def test_spline_matches_scipy(bc_type, w):
    rng = np.random.default_rng(w)
    wp = rng.uniform(-2, 2, (w, 3))
    knots = np.asarray(jtotp.chord_knots(wp))
    s = np.linspace(0, 1, 101)
    p = sample_spline(jnp.asarray(wp), jnp.asarray(s), bc_type=bc_type)
    cs = si.CubicSpline(knots, wp, bc_type=bc_type, axis=0)
    for order, got in enumerate([p.q, p.dq, p.ddq, p.dddq]):
        ref = cs(s, order)
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9 * (1 + np.abs(ref).max()))


def test_chord_knots_are_normalised_chord_length():
    wp = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]])
    np.testing.assert_allclose(jtotp.chord_knots(wp), [0.0, 5 / 6, 1.0])
    assert float(jtotp.chord_knots(np.random.default_rng(0).uniform(size=(9, 7)))[-1]) == 1.0


def test_user_knots_and_batch_vmap():
    rng = np.random.default_rng(1)
    wp = rng.uniform(-1, 1, (4, 6, 2))
    knots = np.array([0.0, 0.1, 0.3, 0.6, 0.8, 1.0])
    s = jnp.linspace(0, 1, 33)
    batched = jax.vmap(lambda w: sample_spline(w, s, jnp.asarray(knots)))(jnp.asarray(wp))
    for b in range(4):
        ref = si.CubicSpline(knots, wp[b], axis=0)(np.asarray(s), 1)
        np.testing.assert_allclose(batched.dq[b], ref, rtol=1e-10, atol=1e-10)


def test_spline_is_differentiable_in_waypoints():
    rng = np.random.default_rng(2)
    wp = jnp.asarray(rng.uniform(-1, 1, (5, 3)))
    s = jnp.linspace(0, 1, 21)
    f = lambda w: jnp.sum(sample_spline(w, s).dq ** 2)
    g = jax.grad(f)(wp)
    d = jnp.asarray(rng.normal(size=wp.shape))
    eps = 1e-6
    fd = (f(wp + eps * d) - f(wp - eps * d)) / (2 * eps)
    np.testing.assert_allclose(jnp.sum(g * d), fd, rtol=1e-7)


def test_accelerator_spline_program_equals_numpy():
    """The spline's compiled program (an accelerator's route, `samples.spline_batch`) against numpy's (a CPU's), both
    one definition (`samples.spline_of`), on a batch with given knots and on one with chord-length knots."""
    from jtotp import _cache, samples

    w, s = np.random.default_rng(4).uniform(-1, 1, (5, 6, 3)), np.linspace(0.0, 1.0, 41)
    for knots, bc_type in ((None, "not-a-knot"), (np.array([0.0, 0.1, 0.3, 0.6, 0.8, 1.0]), "natural")):
        (k, c, p), (k2, c2, p2) = (samples.spline_of(w, s, knots, bc_type),
                                   _cache.in_chunks(samples._spline_program, 4, [w], s, knots, bc_type=bc_type))
        for a, b in ((k, k2), (c, c2), (p.q, p2.q), (p.dq, p2.dq), (p.ddq, p2.ddq), (p.dddq, p2.dddq)):
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
