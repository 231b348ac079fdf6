"""Finite differences: exactness on low-order polynomials, boundary handling, spectra."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax.operators import second_difference_matrix


def test_laplacian_is_exact_on_quadratics_with_dirichlet_values():
    with jax.enable_x64(True):
        grid = stso.Grid1D(10, 2.0, "dirichlet")
        x = grid.x
        u = 3 * x**2 - x + 1  # u(0) = 1, u(2) = 11, u'' = 6
        got = stso.laplacian(jnp.asarray(u), grid, values=(1.0, 11.0))
        np.testing.assert_allclose(got, 6.0, rtol=1e-10)


def test_neumann_mirror_conserves_the_discrete_integral():
    grid = stso.Grid1D(12, 1.0, "neumann")
    u = jnp.asarray(np.random.default_rng(0).normal(size=12))
    assert float(jnp.sum(stso.laplacian(u, grid)) * grid.dV) == pytest.approx(0.0, abs=1e-4)


def test_neumann_flux_value_enters_the_ghost_cell():
    with jax.enable_x64(True):
        grid = stso.Grid1D(8, 1.0, "neumann")
        x = jnp.asarray(grid.x)
        # u = x: outward derivative -1 at x = 0 and +1 at x = 1; a linear profile has u'' = 0
        got = stso.laplacian(x, grid, values=(-1.0, 1.0))
        np.testing.assert_allclose(got, 0.0, atol=1e-10)


def test_periodic_wraps_and_matches_the_continuous_second_derivative_of_a_fourier_mode():
    with jax.enable_x64(True):
        grid = stso.Grid1D(32, 2 * np.pi, "periodic")
        u = jnp.sin(3 * jnp.asarray(grid.x))
        lam = (4 / grid.dx**2) * np.sin(3 * grid.dx / 2) ** 2
        np.testing.assert_allclose(stso.laplacian(u, grid), -lam * u, atol=1e-10)


def test_central_derivative_is_exact_on_quadratics_and_upwind_on_linears():
    with jax.enable_x64(True):
        grid = stso.Grid1D(10, 1.0, "dirichlet")
        x = grid.x
        got = stso.derivative(jnp.asarray(x**2), grid, values=(0.0, 1.0))
        np.testing.assert_allclose(got, 2 * x, rtol=1e-10)
        for scheme in ("backward", "forward"):
            got = stso.derivative(jnp.asarray(2 * x), grid, values=(0.0, 2.0), scheme=scheme)
            np.testing.assert_allclose(got, 2.0, rtol=1e-10)


def test_2d_laplacian_of_a_separable_sine_mode():
    with jax.enable_x64(True):
        grid = stso.Grid2D(9, 7, 1.0, 2.0)
        X, Y = grid.points[..., 0], grid.points[..., 1]
        u = np.sin(2 * np.pi * X / 1.0) * np.sin(1 * np.pi * Y / 2.0)
        hx, hy = grid.spacing
        lam = (4 / hx**2) * np.sin(2 * np.pi * hx / 2) ** 2 + (4 / hy**2) * np.sin(
            np.pi * hy / 4
        ) ** 2
        np.testing.assert_allclose(stso.laplacian(jnp.asarray(u), grid), -lam * u, atol=1e-9)


def test_biharmonic_simply_supported_eigenvalues_tend_to_k_pi_over_a_to_the_fourth():
    grid = stso.Grid1D(63, 1.0, "dirichlet")
    matrix = stso.dense_matrix(lambda u: stso.biharmonic_simply_supported(u, grid), grid.shape)
    eigenvalues = np.sort(np.linalg.eigvalsh(matrix))
    exact = (np.arange(1, 4) * np.pi) ** 4
    # second-order scheme: relative error ~ (k pi dx)^2 / 6
    np.testing.assert_allclose(eigenvalues[:3], exact, rtol=(3 * np.pi * grid.dx) ** 2 / 4)
    # and with the ghost values of simple support, u_xx vanishes at the ends: D4 = D2 @ D2
    d2 = second_difference_matrix(grid)
    np.testing.assert_allclose(matrix, d2 @ d2, rtol=1e-12, atol=1e-6)


def test_operators_reject_batched_fields_and_bad_values():
    grid = stso.Grid1D(8)
    with pytest.raises(ValueError, match="use jax.vmap"):
        stso.laplacian(jnp.zeros((2, 8)), grid)
    with pytest.raises(ValueError, match="boundary values"):
        stso.laplacian(jnp.zeros(8), grid, values=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="periodic"):
        stso.laplacian(jnp.zeros(8), stso.Grid1D(8, 1.0, "periodic"), values=1.0)
    with pytest.raises(ValueError, match="scheme"):
        stso.derivative(jnp.zeros(8), grid, scheme="upwind")
