"""The heat equation kernels against the scheme's exact discrete solutions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax.grid import Grid3D


def discrete_eigenvalue(grid, k, axis=0):
    """-lambda_k of the Dirichlet second difference along ``axis``: A sin(k pi x / a) = -lam."""
    h, a = grid.spacing[axis], grid.lengths[axis]
    return (4 / h**2) * np.sin(k * np.pi * h / (2 * a)) ** 2


@pytest.mark.parametrize("scheme", ["semi_implicit", "explicit"])
def test_sine_mode_decays_by_the_amplification_factor(scheme):
    with jax.enable_x64(True):
        grid = stso.Grid1D(31, 1.0)
        eps, dt, k, n = 0.1, 1e-3, 3, 50
        spde = stso.HeatEquation(grid, dt, diffusivity=eps, scheme=scheme)
        mode = np.sin(k * np.pi * grid.x)[None]
        states = stso.integrate(spde, jnp.asarray(mode), n)
        q = dt * eps * discrete_eigenvalue(grid, k)
        factor = 1 / (1 + q) if scheme == "semi_implicit" else 1 - q
        expected = mode[None] * factor ** np.arange(n + 1)[:, None, None]
        np.testing.assert_allclose(states, expected, rtol=1e-10, atol=1e-13)


def test_time_stepping_error_is_first_order_in_dt():
    with jax.enable_x64(True):
        grid = stso.Grid1D(31, 1.0)
        eps, T, k = 1.0, 0.05, 2
        x0 = jnp.asarray(np.sin(k * np.pi * grid.x))[None]
        exact = np.exp(-eps * discrete_eigenvalue(grid, k) * T) * np.asarray(x0)
        errors = []
        for n in (25, 50, 100, 200):
            spde = stso.HeatEquation(grid, T / n, diffusivity=eps)
            final = stso.integrate(spde, x0, n, save_every=n)[-1]
            errors.append(np.max(np.abs(np.asarray(final) - exact)))
        orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
        np.testing.assert_allclose(orders, 1.0, atol=0.05)


@pytest.mark.slow
def test_separable_2d_solve_equals_the_dense_solve_to_round_off():
    with jax.enable_x64(True):
        grid = stso.Grid2D(9, 7, 1.0, 1.5)
        rhs = jnp.asarray(np.random.default_rng(1).normal(size=(1, 9, 7)))
        fast = stso.HeatEquation(grid, 0.01, diffusivity=0.7, solver="separable")
        dense = stso.HeatEquation(grid, 0.01, diffusivity=0.7, solver="dense")
        np.testing.assert_allclose(fast.implicit_solve(rhs), dense.implicit_solve(rhs), atol=1e-12)
        # and it inverts (I - dt A): applying the operator back recovers rhs
        x = fast.implicit_solve(rhs)
        np.testing.assert_allclose(x - 0.01 * fast.linear(x), rhs, atol=1e-12)


@pytest.mark.parametrize("shape", [(5,), (4, 3), (3, 4, 2)])
def test_separable_solver_equals_the_kronecker_sum_inverse_on_any_number_of_axes(shape):
    """The solve swaps axes into the minor position and back; on 1 to 3 axes of unequal sizes
    (a swapped pair of axes would not even broadcast) it must equal the dense inverse of
    ``I - dt sum_k A_k``, and so must its VJP (the transpose, equal by symmetry)."""
    with jax.enable_x64(True):
        rng = np.random.default_rng(3)
        # symmetric and negative semidefinite, as a Laplacian along an axis is
        matrices = [-(m @ m.T) / n for m, n in ((rng.normal(size=(n, n)), n) for n in shape)]
        total = 0.0
        for k, matrix in enumerate(matrices):
            factors = [np.eye(n) for n in shape]
            factors[k] = matrix
            kron = factors[0]
            for factor in factors[1:]:
                kron = np.kron(kron, factor)
            total = total + kron
        dt = 0.1
        inverse = np.linalg.inv(np.eye(total.shape[0]) - dt * total)
        solver = stso.SeparableImplicitSolver(matrices, dt, n_channels=2)
        rhs = rng.normal(size=(2, *shape))
        want = (rhs.reshape(2, -1) @ inverse.T).reshape(rhs.shape)
        np.testing.assert_allclose(solver(jnp.asarray(rhs)), want, atol=1e-12)
        weights = rng.normal(size=rhs.shape)
        grad = jax.grad(lambda r: jnp.sum(weights * solver(r)))(jnp.asarray(rhs))
        np.testing.assert_allclose(
            grad, (weights.reshape(2, -1) @ inverse).reshape(rhs.shape), atol=1e-12
        )


@pytest.mark.slow
@pytest.mark.parametrize("boundary", ["neumann", "periodic"])
def test_separable_solve_handles_every_boundary(boundary):
    with jax.enable_x64(True):
        grid = stso.Grid2D(6, 5, 1.0, 1.0, boundary)
        rhs = jnp.asarray(np.random.default_rng(2).normal(size=(1, 6, 5)))
        fast = stso.HeatEquation(grid, 0.05, solver="separable")
        dense = stso.HeatEquation(grid, 0.05, solver="dense")
        np.testing.assert_allclose(fast.implicit_solve(rhs), dense.implicit_solve(rhs), atol=1e-12)


def test_nonhomogeneous_dirichlet_values_give_the_linear_steady_state():
    with jax.enable_x64(True):
        grid = stso.Grid1D(15, 1.0)
        spde = stso.HeatEquation(grid, 0.5, diffusivity=1.0, boundary_values=(1.0, 3.0))
        final = stso.integrate(spde, jnp.zeros((1, 15)), 400, save_every=400)[-1]
        np.testing.assert_allclose(final[0], 1.0 + 2.0 * grid.x, atol=1e-9)


def test_explicit_scheme_refuses_dt_beyond_its_stability_limit():
    grid = stso.Grid1D(31, 1.0)
    limit = grid.dx**2 / 2
    stso.HeatEquation(grid, 0.99 * limit, scheme="explicit")
    with pytest.raises(ValueError, match="dt must be <="):
        stso.HeatEquation(grid, 1.01 * limit, scheme="explicit")


def test_step_rejects_batched_state_and_wrong_impulse():
    spde = stso.HeatEquation(stso.Grid1D(8), 0.01)
    with pytest.raises(ValueError, match="jax.vmap"):
        spde.step(jnp.zeros((4, 1, 8)), 0.0, jnp.zeros((1, 8)))
    with pytest.raises(ValueError, match="impulse"):
        spde.step(jnp.zeros((1, 8)), 0.0, jnp.zeros((2, 8)))


def test_user_defined_allen_cahn_runs_without_touching_the_library():
    grid = stso.Grid1D(64, 1.0, "neumann")
    eps = 0.001  # interface width sqrt(2 eps) = 0.045, well inside each phase
    allen_cahn = stso.SemilinearSPDE(
        grid,
        0.01,
        linear=lambda x: eps * stso.laplacian(x[0], grid)[None] + x,
        nonlinear=lambda t, x: -(x**3),
        initial_state=lambda key: 0.1 * jnp.cos(2 * jnp.pi * jnp.asarray(grid.x))[None],
    )
    x0 = allen_cahn.initial_state(None)
    final = stso.integrate(allen_cahn, x0, 1000, save_every=1000)[-1]
    # the phases separate to the stable states +-1 of u - u^3
    assert float(jnp.max(final)) == pytest.approx(1.0, abs=0.02)
    assert float(jnp.min(final)) == pytest.approx(-1.0, abs=0.02)


def test_semilinear_spde_checks_shapes_before_building():
    grid = stso.Grid1D(8)
    with pytest.raises(ValueError, match="initial_state"):
        stso.SemilinearSPDE(
            grid, 0.01, linear=lambda x: x, initial_state=lambda key: jnp.zeros((8,))
        )
    with pytest.raises(ValueError, match="dt"):
        stso.HeatEquation(grid, 0.0)
    with pytest.raises(ValueError, match="dt"):
        stso.HeatEquation(grid, -1.0)


@pytest.mark.parametrize("solver", ["separable", "spectral"])
def test_3d_sine_mode_decays_by_the_amplification_factor(solver):
    with jax.enable_x64(True):
        grid = Grid3D(7, 6, 5, 1.0, 0.8, 1.2, "dirichlet")
        eps, dt = 0.2, 0.01
        spde = stso.HeatEquation(grid, dt, diffusivity=eps, solver=solver)
        X, Y, Z = (grid.points[..., i] for i in range(3))
        mode = np.sin(np.pi * X / 1.0) * np.sin(2 * np.pi * Y / 0.8) * np.sin(np.pi * Z / 1.2)
        lam = sum(discrete_eigenvalue(grid, k, axis) for axis, k in enumerate((1, 2, 1)))
        states = stso.integrate(spde, jnp.asarray(mode)[None], 5)
        factor = 1 / (1 + dt * eps * lam)
        expected = mode[None, None] * factor ** np.arange(6)[:, None, None, None, None]
        np.testing.assert_allclose(states, expected, atol=1e-13)


@pytest.mark.slow
def test_3d_separable_and_spectral_solves_agree_and_a_3d_problem_rolls_out():
    """The two solves are the same matrix on a mixed 3D grid (each equals the dense inverse:
    tests/test_solvers.py); a 3D problem (Gaussian footprints, a region cost) rolls out.
    Slow (~6 s): building a problem (eager MLP init) and compiling its rollout."""
    grid = Grid3D(5, 4, 3, 1.0, 1.0, 1.0, ("periodic", "neumann", "dirichlet"))
    with jax.enable_x64(True):
        rhs = jnp.asarray(np.random.default_rng(5).normal(size=(1, *grid.shape)))
        separable, spectral = (
            stso.HeatEquation(grid, 0.02, diffusivity=0.4, solver=s).implicit_solve
            for s in ("separable", "spectral")
        )
        np.testing.assert_allclose(jax.jit(spectral)(rhs), jax.jit(separable)(rhs), atol=1e-12)
    spde = stso.HeatEquation(grid, 0.02, diffusivity=0.4, solver="spectral")
    region = ((0.0, 0.5), (0.0, 1.0), (0.2, 0.8))
    cost = stso.region_tracking_cost(grid, [(region, 1.0)], kappa=5.0)
    actuation = stso.GaussianActuation(grid, 2, gain=3.0, width=0.2)
    problem = stso.Problem(spde, actuation, stso.MLP(2, hidden=(4,)), cost, horizon=0.1, rho=1.0)
    traj = jax.jit(lambda d, k: stso.rollout(problem, d, k))(
        problem.init_design(jax.random.key(0)), jax.random.key(1)
    )
    assert traj.controls.shape == (5, 2) and np.isfinite(float(traj.state_cost))
    assert float(traj.energy_term) > 0


def test_semilinear_spde_refuses_a_linear_part_that_is_not_linear():
    grid = stso.Grid1D(8, 1.0, "periodic")
    zero = lambda key: jnp.zeros((1, 8))  # noqa: E731
    for bad in (lambda x: stso.laplacian(x[0], grid)[None] - x**3, lambda x: x + 1.0):
        with pytest.raises(ValueError, match="linear must be a linear map"):
            stso.SemilinearSPDE(grid, 0.01, linear=bad, initial_state=zero)
    stso.SemilinearSPDE(grid, 0.01, linear=lambda x: 2.0 * x, initial_state=zero)
