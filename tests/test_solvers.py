"""Implicit solves: the spectral solve against the dense inverse, its VJP, and which solve an
SPDE gets.

The spectral solve ``Q diag(1 / (1 - dt lambda)) Q^T`` and the dense ``(I - dt A)^{-1}`` are the
same matrix, so they agree to float64 round-off: ``cond(I - dt A)`` times ~1e-16 (here at most
~1e2, so 1e-12 is a bound with a margin).
"""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax import problems
from stso_jax.exponential import DensePropagator, SpectralPropagator
from stso_jax.grid import Grid3D
from stso_jax.operators import biharmonic, derivative, fourth_derivative
from stso_jax.solvers import (
    MODAL_SPECTRAL_MIN_NODES_1D,
    SPECTRAL_MIN_NODES_1D,
    DenseImplicitSolver,
    SeparableImplicitSolver,
    SpectralImplicitSolver,
    diagonal_symbol,
)
from stso_jax.transforms import FFT_MIN_LENGTH, SpectralBasis

GRIDS = [
    stso.Grid1D(9, 1.0, "dirichlet"),
    stso.Grid1D(8, 2.0, "neumann"),
    stso.Grid1D(10, 3.0, "periodic"),
    stso.Grid2D(7, 6, 1.0, 1.5, "periodic"),
    stso.Grid2D(6, 5, 1.0, 2.0, ("periodic", "dirichlet")),
    Grid3D(4, 5, 3, 1.0, 0.7, 1.2, "dirichlet"),
    Grid3D(4, 3, 5, 1.0, 1.0, 2.0, ("neumann", "periodic", "dirichlet")),
]
IDS = ["1d-dir", "1d-neu", "1d-per", "2d-per", "2d-mixed", "3d-dir", "3d-mixed"]


def operator(grid):
    """A constant-coefficient, even-order operator: diffusion minus hyper-diffusion plus growth
    (a linearised Swift–Hohenberg / Kuramoto–Sivashinsky part)."""

    def linear(x):
        return (0.7 * stso.laplacian(x[0], grid) - 0.01 * biharmonic(x[0], grid) + 0.5 * x[0])[None]

    return linear


@pytest.mark.parametrize("method", ["fft", "matrix"])
@pytest.mark.parametrize("grid", GRIDS, ids=IDS)
def test_spectral_solve_equals_the_dense_inverse_and_so_does_its_vjp(grid, method):
    with jax.enable_x64(True):
        dt = 0.01
        linear = operator(grid)
        shape = (1, *grid.shape)
        basis = SpectralBasis(grid, method)
        symbol = diagonal_symbol(linear, basis, shape)
        assert symbol is not None
        fast = SpectralImplicitSolver(basis, symbol, dt)
        matrix = stso.dense_matrix(linear, shape)
        inverse = np.linalg.inv(np.eye(grid.size) - dt * matrix)
        rng = np.random.default_rng(0)
        rhs = jnp.asarray(rng.normal(size=shape))
        cotangent = jnp.asarray(rng.normal(size=shape))

        @jax.jit
        def solve_and_differentiate(rhs, cotangent):
            (pulled,) = jax.vjp(fast, rhs)[1](cotangent)
            _, pushed = jax.jvp(fast, (rhs,), (cotangent,))
            return fast(rhs), pulled, pushed

        x, pulled, pushed = solve_and_differentiate(rhs, cotangent)
        np.testing.assert_allclose(np.ravel(x), inverse @ np.ravel(rhs), atol=1e-12)
        # reverse mode: the VJP is the transpose of the inverse applied to the cotangent
        np.testing.assert_allclose(np.ravel(pulled), inverse.T @ np.ravel(cotangent), atol=1e-12)
        # forward mode works too (no custom VJP in the way)
        np.testing.assert_allclose(np.ravel(pushed), inverse @ np.ravel(cotangent), atol=1e-12)


@pytest.mark.parametrize("grid", GRIDS, ids=IDS)
def test_symbol_read_off_is_the_analytic_one(grid):
    """For the Laplacian the symbol is sum_k -(4 / h_k^2) sin^2(theta_k) per mode."""
    with jax.enable_x64(True):
        basis = SpectralBasis(grid)
        symbol = diagonal_symbol(
            lambda x: stso.laplacian(x[0], grid)[None], basis, (1, *grid.shape)
        )
        expected = basis.laplacian_symbol()
        np.testing.assert_allclose(
            symbol, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max()
        )


def test_operators_that_are_not_diagonal_in_the_basis_are_detected():
    grid = stso.Grid1D(16, 1.0, "periodic")
    shape = (1, 16)
    basis = SpectralBasis(grid)
    coefficient = 1.0 + 0.5 * np.sin(2 * np.pi * grid.x)
    cases = {
        "advection (odd, not symmetric)": lambda x: derivative(x[0], grid)[None],
        "variable diffusivity": lambda x: (coefficient * stso.laplacian(x[0], grid))[None],
        "a spatially varying reaction": lambda x: (coefficient * x[0])[None],
    }
    for name, linear in cases.items():
        assert diagonal_symbol(linear, basis, shape) is None, name
    # the fourth derivative on every kind of wall is diagonal (the square of the second)
    for boundary in ("dirichlet", "neumann", "periodic"):
        wall = stso.Grid1D(12, 1.0, boundary)
        d4 = diagonal_symbol(
            lambda x, g=wall: fourth_derivative(x[0], g)[None], SpectralBasis(wall), (1, 12)
        )
        assert d4 is not None and np.all(d4 >= -1e-12 * d4.max())  # >= 0 up to round-off
    # two channels: diagonal channel by channel, unless the linear part couples them
    rates = np.array([1.0, 0.3])[:, None]
    own = diagonal_symbol(lambda x: rates * x, basis, (2, 16))
    np.testing.assert_allclose(own, np.broadcast_to([[1.0], [0.3]], (2, 16)), rtol=1e-12)
    assert diagonal_symbol(lambda x: rates * x + 0.1 * x[::-1], basis, (2, 16)) is None


def test_two_species_diffusing_at_their_own_rates_take_the_spectral_solves():
    """A two-field state (Gray–Scott's u, v on a periodic square, diffusivities 0.2 and 0.1,
    a walled axis too): the spectral solve and the exponential propagator equal the dense
    matrices of the same linear part to float64 round-off; a coupling of the fields in the
    linear part gets the dense ones."""
    with jax.enable_x64(True):
        grid = stso.Grid2D(6, 5, 6.0, 5.0, ("periodic", "neumann"))
        shape = (2, *grid.shape)
        rates = jnp.array([0.2, 0.1])[:, None, None]

        def linear(x):
            return rates * jax.vmap(lambda f: stso.laplacian(f, grid))(x) - 0.05 * x

        def spde(scheme, linear=linear):
            return stso.SemilinearSPDE(
                grid,
                0.5,
                linear=linear,
                initial_state=lambda key: jnp.zeros(shape),
                n_channels=2,
                noise_channels=(0, 1),
                scheme=scheme,
            )

        matrix = stso.dense_matrix(linear, shape)
        rng = np.random.default_rng(0)
        rhs = jnp.asarray(rng.normal(size=shape))
        solve = spde("semi_implicit").implicit_solve
        assert isinstance(solve, SpectralImplicitSolver)
        assert solve.modal_shape == (2, *SpectralBasis(grid).shape)
        inverse = np.linalg.inv(np.eye(matrix.shape[0]) - 0.5 * matrix)
        np.testing.assert_allclose(np.ravel(solve(rhs)), inverse @ np.ravel(rhs), atol=1e-12)
        fast = spde("etdrk2").exponential_propagator
        assert isinstance(fast, SpectralPropagator)
        dense = DensePropagator(matrix, 0.5, shape)
        for name in ("exp", "phi1", "phi2"):
            got = fast.from_basis(fast.apply(name, fast.to_basis(rhs)))
            want = dense.from_basis(dense.apply(name, dense.to_basis(rhs)))
            np.testing.assert_allclose(got, want, atol=1e-12)
        coupled = spde("etdrk2", lambda x: linear(x) + 0.1 * x[::-1])
        assert isinstance(coupled.exponential_propagator, DensePropagator)


@pytest.mark.slow
def test_the_default_solve_is_dense_on_small_1d_grids_and_spectral_on_large_ones():
    def allen_cahn(n, boundary="periodic", **kwargs):
        grid = stso.Grid1D(n, 10.0, boundary)
        return stso.SemilinearSPDE(
            grid,
            0.01,
            linear=lambda x: (stso.laplacian(x[0], grid) + x[0])[None],
            nonlinear=lambda t, x: -(x**3),
            initial_state=lambda key: jnp.zeros((1, n)),
            **kwargs,
        )

    assert isinstance(allen_cahn(64).implicit_solve, DenseImplicitSolver)
    # a step with a solve keeps the dense inverse up to 512 nodes (modal rollouts: 128)
    assert isinstance(allen_cahn(MODAL_SPECTRAL_MIN_NODES_1D).implicit_solve, DenseImplicitSolver)
    assert isinstance(allen_cahn(SPECTRAL_MIN_NODES_1D).implicit_solve, SpectralImplicitSolver)
    assert isinstance(allen_cahn(16, solver="spectral").implicit_solve, SpectralImplicitSolver)
    with pytest.raises(ValueError, match="solver"):
        allen_cahn(16, solver="separable")
    # a linear part the basis does not diagonalise keeps the dense solve, or refuses "spectral"
    grid = stso.Grid1D(SPECTRAL_MIN_NODES_1D, 1.0, "periodic")
    advective = dict(
        linear=lambda x: (stso.laplacian(x[0], grid) - derivative(x[0], grid))[None],
        initial_state=lambda key: jnp.zeros((1, grid.size)),
    )
    spde = stso.SemilinearSPDE(grid, 1e-4, **advective)
    assert isinstance(spde.implicit_solve, DenseImplicitSolver)
    with pytest.raises(ValueError, match="diagonal"):
        stso.SemilinearSPDE(grid, 1e-4, solver="spectral", **advective)
    # in 2D a diagonal linear part is solved spectrally at any size (dense is N^2 there)
    grid2 = stso.Grid2D(6, 6, 1.0, 1.0, "periodic")
    spde2 = stso.SemilinearSPDE(
        grid2,
        0.01,
        linear=lambda x: stso.laplacian(x[0], grid2)[None],
        initial_state=lambda key: jnp.zeros((1, 6, 6)),
    )
    assert isinstance(spde2.implicit_solve, SpectralImplicitSolver)


@pytest.mark.slow
def test_documented_default_runs_keep_their_solves():
    """heat1d (64 nodes) keeps the dense inverse, heat2d (25 x 25) the separable solve with
    modal rollouts: their results stay bit-identical to those before the spectral solves."""
    assert isinstance(problems.build("heat1d").spde.implicit_solve, DenseImplicitSolver)
    heat2d = problems.build("heat2d").spde
    assert isinstance(heat2d.implicit_solve, SeparableImplicitSolver)
    assert heat2d.modal_solver is heat2d.implicit_solve
    for name in ("burgers1d", "nagumo1d"):
        assert isinstance(problems.build(name).spde.implicit_solve, DenseImplicitSolver)
    from stso_jax.problems.heat1d import Heat1DConfig
    from stso_jax.problems.heat2d import Heat2DConfig

    big1d = problems.build("heat1d", Heat1DConfig(n_points=MODAL_SPECTRAL_MIN_NODES_1D)).spde
    assert isinstance(big1d.modal_solver, SpectralImplicitSolver)
    # with boundary forcing (F != 0: no modal rollout) the heat equation keeps the dense solve
    grid = stso.Grid1D(MODAL_SPECTRAL_MIN_NODES_1D)
    forced = stso.HeatEquation(grid, 0.01, boundary_values=1.0)
    assert isinstance(forced.implicit_solve, DenseImplicitSolver)
    # in 2D the spectral solve replaces the separable one where an axis takes FFTs
    assert isinstance(
        problems.build("heat2d", Heat2DConfig(n=64)).spde.modal_solver, SeparableImplicitSolver
    )
    long_axis = stso.HeatEquation(stso.Grid2D(FFT_MIN_LENGTH, 8), 0.01)
    assert isinstance(long_axis.modal_solver, SpectralImplicitSolver)
    assert long_axis.modal_solver.basis.axis_methods == ("fft", "matrix")


def test_implicit_step_that_flips_a_growing_mode_is_refused():
    """A real eigenvalue with dt lambda >= 1 makes the step's factor 1 / (1 - dt lambda)
    negative or infinite (a mode the equation grows by e^(dt lambda) flips sign instead): every
    solver refuses it, warns for 1/2 < dt lambda < 1, and is silent at or below 1/2."""
    grid = stso.Grid1D(8, 1.0, "periodic")
    basis = SpectralBasis(grid)
    matrices = {
        "spectral": lambda rate, dt: SpectralImplicitSolver(basis, np.full(basis.shape, rate), dt),
        "separable": lambda rate, dt: SeparableImplicitSolver([rate * np.eye(8)], dt),
        "dense symmetric": lambda rate, dt: DenseImplicitSolver(rate * np.eye(8), dt, (1, 8)),
        # upper triangular: real eigenvalues (the diagonal) of a non-symmetric matrix
        "dense non-symmetric": lambda rate, dt: DenseImplicitSolver(
            rate * np.eye(8) + np.triu(np.ones((8, 8)), 1), dt, (1, 8)
        ),
    }
    for build in matrices.values():
        for dt in (0.5, 0.75):  # dt lambda = 1 (singular) and 1.5 (factor -2)
            with pytest.raises(ValueError, match=r"dt must be < 1 / lambda = 0\.5"):
                build(2.0, dt)
        with pytest.warns(UserWarning, match=r"1 / \(1 - dt lambda\) = 5 per step"):
            build(2.0, 0.4)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            build(2.0, 0.25)  # dt lambda = 1/2
            build(-1e4, 1.0)  # decaying modes: any dt
    with pytest.raises(ValueError, match="symbol must have shape"):
        SpectralImplicitSolver(basis, np.zeros(3), 0.1)


def test_semilinear_growth_in_the_implicit_part_is_refused_before_it_flips_sign():
    """u_t = 0.01 u_xx + 8 u at dt = 0.25: the implicit step's factor for the constant mode is
    1 / (1 - 2) = -1 (the state alternates +-0.5 where it grows by e^2 a step); refused at
    construction, naming the limit, and accepted at a dt that follows it."""
    grid = stso.Grid1D(16, 1.0, "neumann")

    def spde(dt):
        return stso.SemilinearSPDE(
            grid,
            dt,
            linear=lambda x: 0.01 * stso.laplacian(x[0], grid)[None] + 8.0 * x,
            initial_state=lambda key: jnp.full((1, 16), 0.5),
        )

    with pytest.raises(ValueError, match=r"1 / lambda = 0\.125.*e\^\(dt lambda\) = 7\.39"):
        spde(0.25)
    assert spde(0.01).implicit_solve is not None
