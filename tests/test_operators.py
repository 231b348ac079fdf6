"""Finite differences: exactness on low-order polynomials, boundary handling, spectra, the
order of accuracy on periodic grids, 3D and mixed boundaries."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax.grid import Grid3D
from stso_jax.operators import biharmonic, fourth_derivative, second_difference_matrix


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


def test_periodic_derivatives_converge_to_those_of_a_trigonometric_function_at_second_order():
    """u = sin(2 pi x / L) + 0.5 cos(6 pi x / L) on [0, L) periodic; central differences of
    first, second and fourth order have errors C h^2 + O(h^4), so halving h divides the max
    error by 4: the observed order log2(e_h / e_{h/2}) is 2 within 0.05 at these resolutions
    (the h^4 term is below 1 % of the h^2 term from n = 32 on)."""
    with jax.enable_x64(True):
        length = 3.0
        a, b = 2 * np.pi / length, 6 * np.pi / length

        def exact(x):
            u = np.sin(a * x) + 0.5 * np.cos(b * x)
            du = a * np.cos(a * x) - 0.5 * b * np.sin(b * x)
            d2u = -(a**2) * np.sin(a * x) - 0.5 * b**2 * np.cos(b * x)
            d4u = a**4 * np.sin(a * x) + 0.5 * b**4 * np.cos(b * x)
            return u, du, d2u, d4u

        errors = {"d1": [], "d2": [], "d4": []}
        for n in (32, 64, 128):
            grid = stso.Grid1D(n, length, "periodic")
            u, du, d2u, d4u = exact(grid.x)
            u = jnp.asarray(u)
            errors["d1"].append(np.abs(stso.derivative(u, grid) - du).max())
            errors["d2"].append(np.abs(stso.second_derivative(u, grid) - d2u).max())
            errors["d4"].append(np.abs(fourth_derivative(u, grid) - d4u).max())
        for name, e in errors.items():
            orders = np.log2(np.array(e[:-1]) / np.array(e[1:]))
            np.testing.assert_allclose(orders, 2.0, atol=0.05, err_msg=name)


def test_periodic_operators_act_on_fourier_modes_by_their_symbols():
    with jax.enable_x64(True):
        grid = stso.Grid1D(24, 2 * np.pi, "periodic")
        h, k = grid.dx, 5
        u = jnp.asarray(np.cos(k * grid.x))
        np.testing.assert_allclose(
            stso.derivative(u, grid), -np.sin(k * h) / h * np.sin(k * grid.x), atol=1e-12
        )
        np.testing.assert_allclose(
            fourth_derivative(u, grid), (16 / h**4) * np.sin(k * h / 2) ** 4 * u, atol=1e-9
        )


@pytest.mark.parametrize("boundary", ["dirichlet", "neumann", "periodic"])
def test_fourth_derivative_is_the_square_of_the_second_difference(boundary):
    grid = stso.Grid1D(10, 1.0, boundary)
    d2 = second_difference_matrix(grid)
    d4 = stso.dense_matrix(lambda u: fourth_derivative(u, grid), grid.shape)
    np.testing.assert_allclose(d4, d2 @ d2, rtol=1e-12, atol=1e-9)
    if boundary == "dirichlet":  # simple support: the existing biharmonic
        simply = stso.dense_matrix(lambda u: stso.biharmonic_simply_supported(u, grid), (10,))
        np.testing.assert_array_equal(
            stso.dense_matrix(lambda u: biharmonic(u, grid), grid.shape), simply
        )


def test_biharmonic_on_a_periodic_2d_grid_of_a_fourier_mode():
    with jax.enable_x64(True):
        grid = stso.Grid2D(16, 12, 2.0, 1.5, "periodic")
        hx, hy = grid.spacing
        X, Y = grid.points[..., 0], grid.points[..., 1]
        u = np.cos(2 * np.pi * 2 * X / 2.0) * np.sin(2 * np.pi * Y / 1.5)
        lam = (4 / hx**2) * np.sin(2 * np.pi * 2 * hx / 4.0) ** 2 + (4 / hy**2) * np.sin(
            2 * np.pi * hy / 3.0
        ) ** 2
        np.testing.assert_allclose(biharmonic(jnp.asarray(u), grid), lam**2 * u, atol=1e-8)


def test_3d_and_mixed_boundaries_take_each_axis_its_own_ghosts():
    with jax.enable_x64(True):
        # periodic in x, Dirichlet in y, Neumann in z: a product of each axis's eigenmode
        grid = Grid3D(8, 7, 6, 2.0, 1.0, 1.5, ("periodic", "dirichlet", "neumann"))
        X, Y, Z = (grid.points[..., i] for i in range(3))
        u = np.cos(2 * np.pi * X / 2.0) * np.sin(2 * np.pi * Y / 1.0) * np.cos(np.pi * Z / 1.5)
        hx, hy, hz = grid.spacing
        lam = (
            (4 / hx**2) * np.sin(np.pi * hx / 2.0) ** 2
            + (4 / hy**2) * np.sin(np.pi * hy / 1.0) ** 2
            + (4 / hz**2) * np.sin(np.pi * hz / 3.0) ** 2
        )
        np.testing.assert_allclose(stso.laplacian(jnp.asarray(u), grid), -lam * u, atol=1e-9)
        # boundary values are refused on the periodic axis only
        values = ((0.0, 0.0), (1.0, 2.0), (0.5, -0.5))
        stso.laplacian(jnp.zeros(grid.shape), grid, values=values)
        with pytest.raises(ValueError, match="axis 0"):
            stso.laplacian(jnp.zeros(grid.shape), grid, values=1.0)
