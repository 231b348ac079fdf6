"""Noise: the generator, the dt/dV scaling, and the stationary law of a heat eigenmode."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend.random import threefry_2x32

import stso_jax as stso
from stso_jax.noise import key_words, standard_normal, threefry2x32, words_to_normal


def test_threefry_matches_the_random123_known_answers_and_jax():
    cases = [
        ((0, 0), (0, 0), (0x6B200159, 0x99BA4EFE)),
        ((0xFFFFFFFF, 0xFFFFFFFF), (0xFFFFFFFF, 0xFFFFFFFF), (0x1CB996FC, 0xBB002BE7)),
        ((0x13198A2E, 0x03707344), (0x243F6A88, 0x85A308D3), (0xC4923A9C, 0x483DF7A0)),
    ]
    for key, counter, expected in cases:
        key = jnp.array(key, jnp.uint32)
        out = threefry2x32(
            key, jnp.array([counter[0]], jnp.uint32), jnp.array([counter[1]], jnp.uint32)
        )
        assert (int(out[0][0]), int(out[1][0])) == expected
    rng = np.random.default_rng(0)
    key = jnp.asarray(rng.integers(0, 2**32, 2, dtype=np.uint64).astype(np.uint32))
    x = jnp.asarray(rng.integers(0, 2**32, 200, dtype=np.uint64).astype(np.uint32))
    ours = threefry2x32(key, x[:100], x[100:])
    np.testing.assert_array_equal(np.concatenate(ours), threefry_2x32(key, x))


def test_standard_normal_uses_the_hash_words_unchanged():
    """standard_normal passes the hash's two words through a two-output reduction (one kernel
    on XLA:CPU); compiled, nodes i and 11 + i must still get the normals of the two words of
    counter (i, step), every bit."""
    key, step, shape = jax.random.key(5), 11, (3, 7)  # 21 nodes: an odd count
    got = jax.jit(lambda k: standard_normal(k, step, shape))(key)

    @jax.jit
    def plain(key):
        counter = jnp.arange(11, dtype=jnp.uint32)
        a, b = threefry2x32(key_words(key), counter, jnp.full((11,), step, jnp.uint32))
        return words_to_normal(jnp.concatenate([a, b])[:21]).reshape(shape)

    np.testing.assert_array_equal(np.asarray(got), np.asarray(plain(key)))


@pytest.mark.slow
def test_standard_normal_moments_and_independence_across_steps_and_keys():
    key = jax.random.key(3)
    z = jax.vmap(lambda n: standard_normal(key, n, (1000,)))(jnp.arange(100))
    z = np.asarray(z, np.float64)
    m = z.size
    assert abs(z.mean()) < 4 / np.sqrt(m)
    assert abs(z.var() - 1) < 4 * np.sqrt(2 / m)
    assert abs((z**4).mean() - 3) < 4 * np.sqrt(96 / m)
    # neighbouring steps, neighbouring nodes and two keys are uncorrelated
    for a, b in [(z[:-1], z[1:]), (z[:, :-1], z[:, 1:])]:
        assert abs(np.mean(a * b)) < 4 / np.sqrt(a.size)
    other = np.asarray(standard_normal(jax.random.key(4), 0, (1000,)))
    assert abs(np.mean(other * z[0])) < 4 / np.sqrt(1000)
    # the tails are Gaussian: P(|z| > 3) = 0.0027
    tail = np.mean(np.abs(z) > 3)
    assert abs(tail - 0.0026998) < 4 * np.sqrt(0.0027 / m)


def test_increment_variance_is_dt_over_dV():
    grid = stso.Grid2D(10, 10, 1.0, 2.0)
    dt = 0.02
    key = jax.random.key(0)
    dw = jax.vmap(lambda n: stso.cylindrical_increment(key, n, (1, *grid.shape), dt, grid.dV))(
        jnp.arange(400)
    )
    samples = np.asarray(dw, np.float64).size
    expected = dt / grid.dV
    assert np.var(np.asarray(dw)) == pytest.approx(expected, rel=4 * np.sqrt(2 / samples))


def test_same_key_and_step_give_the_same_noise():
    key = jax.random.key(7)
    a = standard_normal(key, 5, (3, 4))
    b = jax.jit(lambda k: standard_normal(k, 5, (3, 4)))(key)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, standard_normal(key, 6, (3, 4)))


@pytest.mark.slow
@pytest.mark.parametrize("k", [1, 3])
def test_stationary_variance_of_a_heat_eigenmode_matches_the_schemes_closed_form(k):
    """Mode c = <h, e_k> obeys c' = (c + rho^-1/2 xi) / (1 + q), xi ~ N(0, dt), q = dt eps lam_k,
    so its stationary variance is dt / (rho ((1 + q)^2 - 1)) -> 1 / (2 rho eps lam_k) as dt -> 0.
    After n steps from 0 the variance is that times 1 - (1 + q)^(-2n), here > 0.999."""
    with jax.enable_x64(True):
        grid = stso.Grid1D(15, 1.0)
        eps, dt, rho, n_steps, n_paths = 1.0, 0.01, 2.0, 40, 4000
        spde = stso.HeatEquation(grid, dt, diffusivity=eps)
        keys = jax.random.split(jax.random.key(11), n_paths)
        final = jax.vmap(
            lambda key: stso.integrate(
                spde, jnp.zeros((1, 15)), n_steps, key=key, rho=rho, save_every=n_steps
            )[-1, 0]
        )(keys)
        e_k = np.sqrt(2.0) * np.sin(k * np.pi * grid.x)
        c = np.asarray(final) @ e_k * grid.dV
        lam = (4 / grid.dx**2) * np.sin(k * np.pi * grid.dx / 2) ** 2
        q = dt * eps * lam
        assert (1 + q) ** (-2 * n_steps) < 1e-3  # stationary to well within the MC error
        stationary = dt / (rho * ((1 + q) ** 2 - 1))
        # sample variance of n Gaussians has relative standard error sqrt(2 / n)
        assert np.var(c) == pytest.approx(stationary, rel=4 * np.sqrt(2 / n_paths))
        # and the modes are uncorrelated (the basis diagonalises the scheme)
        other = np.asarray(final) @ (np.sqrt(2.0) * np.sin((k + 1) * np.pi * grid.x)) * grid.dV
        assert abs(np.corrcoef(c, other)[0, 1]) < 4 / np.sqrt(n_paths)


def test_extreme_words_give_finite_symmetric_normals():
    from stso_jax.noise import words_to_normal

    for dtype in (jnp.float32, jnp.float64):
        with jax.enable_x64(dtype == jnp.float64):
            words = jnp.array([0, 0xFF, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF, 0x7FFFFF00], jnp.uint32)
            z = np.asarray(words_to_normal(words, dtype))
            assert np.all(np.isfinite(z)) and np.abs(z).max() < 5.5
            # flipping the sign bit negates the value exactly
            np.testing.assert_array_equal(
                z, -np.asarray(words_to_normal(words ^ jnp.uint32(0x80000000), dtype))
            )
