"""Rollouts in modal coordinates: the same chain as in the state's own coordinates.

Where the SPDE's step is diagonal in an orthonormal basis (the heat equation with the separable
solve) the rollout carries ``c = Q^T X`` and draws the noise as modal coefficients
(stso_jax/rollouts.py). These checks are exact identities: ``Q`` is orthogonal, and the modal
chain is the physical chain driven by the rotated increments ``Q dW``.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax import problems
from stso_jax.noise import cylindrical_increment
from stso_jax.problems.heat2d import Heat2DConfig
from stso_jax.rollouts import state_coordinates
from stso_jax.solvers import SpectralImplicitSolver


def non_square_heat_problem(boundary_values=0.0):
    """2D heat on a 9 x 7 grid (non-square, so the modal axes come out swapped), a nonzero
    initial field, CNN policy."""
    grid = stso.Grid2D(9, 7, 1.0, 0.8, "dirichlet")
    initial = np.random.default_rng(0).normal(size=grid.shape)
    spde = stso.HeatEquation(
        grid, 0.02, diffusivity=0.3, boundary_values=boundary_values, initial=initial
    )
    cost = stso.region_tracking_cost(grid, [(((0.2, 0.5), (0.1, 0.4)), 1.0)], kappa=10.0)
    actuation = stso.GaussianActuation(grid, 3, gain=2.0, width=0.15, init_low=0.2, init_high=0.8)
    policy = stso.CNN(3, features=(2, 2), stencil=True)
    return stso.Problem(spde, actuation, policy, cost, horizon=0.1, rho=4.0, name="modal")


def test_modal_change_of_basis_is_orthogonal_and_diagonalises_the_solve():
    with jax.enable_x64(True):
        solver = non_square_heat_problem().spde.modal_solver
        assert solver.modal_shape == (1, 7, 9)
        n = 9 * 7
        unit = jnp.eye(n).reshape(n, 1, 9, 7)
        q_t = jax.vmap(solver.to_modal)(unit).reshape(n, n).T  # columns: Q^T e_j
        np.testing.assert_allclose(q_t.T @ q_t, np.eye(n), atol=1e-13)
        x = jnp.asarray(np.random.default_rng(1).normal(size=(1, 9, 7)))
        np.testing.assert_allclose(solver.from_modal(solver.to_modal(x)), x, atol=1e-13)
        symbol = jnp.asarray(solver.modal_symbol)
        np.testing.assert_allclose(
            solver(x), solver.from_modal(symbol * solver.to_modal(x)), atol=1e-13
        )


@pytest.mark.slow
def test_rollouts_step_in_modal_coordinates_only_where_the_step_is_diagonal():
    assert state_coordinates(non_square_heat_problem()).noise_shape == (1, 7, 9)
    assert state_coordinates(problems.build("heat2d")).modal
    # a constant boundary forcing F, a reaction term, an actuation whose force is not m^T u,
    # a dense solve, a 1D dense solve: the state itself
    base = non_square_heat_problem()

    class Reacting(stso.HeatEquation):
        def nonlinear(self, t, x):
            return -x

    class Saturating(stso.GaussianActuation):
        def force(self, prepared, u, x):
            return super().force(prepared, jnp.tanh(u), x)

    spde, actuation = base.spde, base.actuation
    reacting = Reacting(spde.grid, spde.dt, diffusivity=spde.diffusivity)
    saturating = Saturating(spde.grid, 3, gain=2.0, width=0.15)
    assert reacting.modal_solver is None
    for problem in (
        non_square_heat_problem(boundary_values=1.0),
        stso.Problem(reacting, actuation, base.policy, base.cost, horizon=0.1, rho=4.0),
        stso.Problem(spde, saturating, base.policy, base.cost, horizon=0.1, rho=4.0),
        problems.build("heat2d", Heat2DConfig(solver="dense")),
        problems.build("heat1d"),
    ):
        assert not state_coordinates(problem).modal


def physical_chain(problem, design, key, *, controlled=True, score_function=False):
    """The rollout of ``problem`` written out in the state's own coordinates, driven by the
    rotated increments ``Q dW`` of the modal draws: ``(states, J, N, P, surrogate)``."""
    spde, actuation, cost = problem.spde, problem.actuation, problem.cost
    solver, sg = spde.modal_solver, jax.lax.stop_gradient
    dt, dV, rho = problem.dt, problem.grid.dV, problem.rho
    key_init, key_noise = jax.random.split(key)
    x = spde.initial_state(key_init)
    footprints = actuation.prepare(design["actuators"])
    states, j, noise, energy, surrogate = [x], 0.0, 0.0, 0.0, 0.0
    for n in range(problem.n_steps):
        seen = sg(x) if score_function else x
        if controlled:
            u = problem.controls(design["policy"], seen, n * dt)
            phi = actuation.force(footprints, u, seen)
        else:
            phi = jnp.zeros(spde.noise_shape)
        dw = solver.from_modal(cylindrical_increment(key_noise, n, solver.modal_shape, dt, dV))
        phi_dyn = sg(phi) if score_function else phi
        x = spde.step(x, n * dt, dt * phi_dyn + dw / math.sqrt(rho))
        states.append(x)
        j += cost.running((n + 1) * dt, x) * dt
        noise += jnp.sum(phi_dyn * dw) * dV
        energy += jnp.sum(phi_dyn**2) * dV * dt
        shifted = dw + math.sqrt(rho) * phi_dyn * dt
        surrogate += -math.sqrt(rho) * jnp.sum(phi * shifted) * dV
        surrogate += 0.5 * rho * jnp.sum(phi**2) * dV * dt
    return jnp.stack(states), j, noise, energy, surrogate


@pytest.mark.slow
@pytest.mark.parametrize("controlled", [True, False])
def test_modal_rollout_is_the_physical_chain_driven_by_the_rotated_noise(controlled):
    with jax.enable_x64(True):
        problem = non_square_heat_problem()
        design = problem.init_design(jax.random.key(0))
        key = jax.random.key(3)
        traj = stso.rollout(
            problem, design, key, options=stso.RolloutOptions(save_every=1, controlled=controlled)
        )
        states, j, noise, energy, _ = physical_chain(problem, design, key, controlled=controlled)
        # float64 round-off of a few 9 x 9 and 7 x 7 changes of basis per step: ~1e-15 relative
        np.testing.assert_allclose(traj.states, states, rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose(traj.state_cost, j, rtol=1e-11)
        np.testing.assert_allclose(traj.noise_term, noise, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(traj.energy_term, energy, rtol=1e-11, atol=1e-15)
        # saving every 5th state gives those states
        every = stso.rollout(
            problem, design, key, options=stso.RolloutOptions(save_every=5, controlled=controlled)
        )
        np.testing.assert_allclose(every.states, states[::5], rtol=1e-11, atol=1e-13)


@pytest.mark.slow
@pytest.mark.parametrize("score_function", [False, True])
@pytest.mark.parametrize("remat", [False, True])
def test_modal_rollout_gradient_is_the_physical_chains(remat, score_function):
    # all of J, N, P (pathwise) or the likelihood-ratio surrogate, through policy and positions
    with jax.enable_x64(True):
        problem = non_square_heat_problem()
        design = problem.init_design(jax.random.key(1))
        key = jax.random.key(5)

        def modal(d):
            t = stso.rollout(
                problem,
                d,
                key,
                options=stso.RolloutOptions(remat=remat, score_function=score_function),
            )
            if score_function:
                return t.surrogate
            return t.state_cost + 0.5 * t.energy_term + 0.3 * t.noise_term

        def physical(d):
            _, j, noise, energy, surrogate = physical_chain(
                problem, d, key, score_function=score_function
            )
            return surrogate if score_function else j + 0.5 * energy + 0.3 * noise

        got, want = jax.grad(modal)(design), jax.grad(physical)(design)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            assert np.all(np.isfinite(a))
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * np.abs(b).max())


def periodic_heat_problem():
    """2D heat on a periodic x Dirichlet 8 x 6 grid with the spectral solve: modal rollouts in
    the real-Fourier x sine basis; the actuators' footprints wrap in x."""
    grid = stso.Grid2D(8, 6, 1.0, 0.7, ("periodic", "dirichlet"))
    initial = np.random.default_rng(1).normal(size=grid.shape)
    spde = stso.HeatEquation(grid, 0.02, diffusivity=0.3, initial=initial, solver="spectral")
    cost = stso.region_tracking_cost(grid, [(((0.0, 0.4), (0.1, 0.4)), 1.0)], kappa=10.0)
    actuation = stso.GaussianActuation(grid, 3, gain=2.0, width=0.15, init_low=0.0, init_high=1.0)
    policy = stso.MLP(3, hidden=(6,))
    return stso.Problem(spde, actuation, policy, cost, horizon=0.1, rho=4.0, name="modal-fft")


@pytest.mark.slow
def test_spectral_modal_rollout_and_its_gradient_are_the_physical_chains():
    """Slow (~15 s): the physical chain is an eager Python loop, differentiated too."""
    with jax.enable_x64(True):
        problem = periodic_heat_problem()
        solver = problem.spde.modal_solver
        assert isinstance(solver, SpectralImplicitSolver)
        assert state_coordinates(problem).noise_shape == (1, 6, 8)  # swapped, as separable's
        design = problem.init_design(jax.random.key(0))
        key = jax.random.key(3)
        traj = stso.rollout(problem, design, key, options=stso.RolloutOptions(save_every=1))
        states, j, noise, energy, _ = physical_chain(problem, design, key)
        np.testing.assert_allclose(traj.states, states, rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose(traj.state_cost, j, rtol=1e-11)
        np.testing.assert_allclose(traj.noise_term, noise, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(traj.energy_term, energy, rtol=1e-11, atol=1e-15)

        def modal(d):
            t = stso.rollout(problem, d, key, options=stso.RolloutOptions(remat=True))
            return t.state_cost + 0.5 * t.energy_term + 0.3 * t.noise_term

        def physical(d):
            _, j, noise, energy, _ = physical_chain(problem, d, key)
            return j + 0.5 * energy + 0.3 * noise

        got, want = jax.grad(modal)(design), jax.grad(physical)(design)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * np.abs(b).max())
