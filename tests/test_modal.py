"""Rollouts in modal coordinates: the same chain as in the state's own coordinates.

Where the SPDE's step is diagonal in an orthonormal basis (the heat equation with the separable
solve) the rollout carries ``c = Q^T X`` and draws the noise as modal coefficients
(stso_jax/rollout.py). These checks are exact identities: ``Q`` is orthogonal, and the modal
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
from stso_jax.rollout import state_coordinates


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


def test_rollouts_step_in_modal_coordinates_only_where_the_step_is_diagonal():
    assert state_coordinates(non_square_heat_problem()).noise_shape == (1, 7, 9)
    assert type(state_coordinates(problems.build("heat2d"))).__name__ == "_ModalCoordinates"
    # a constant boundary forcing F, a dense solve, a 1D dense solve: the state itself
    for problem in (
        non_square_heat_problem(boundary_values=1.0),
        problems.build("heat2d", Heat2DConfig(solver="dense")),
        problems.build("heat1d"),
    ):
        assert type(state_coordinates(problem)).__name__ == "_StateCoordinates"
        assert problem.spde.modal_solver is None or problem.spde.boundary_forcing.any()


@pytest.mark.parametrize("controlled", [True, False])
def test_modal_rollout_is_the_physical_chain_driven_by_the_rotated_noise(controlled):
    with jax.enable_x64(True):
        problem = non_square_heat_problem()
        spde, actuation, cost = problem.spde, problem.actuation, problem.cost
        solver = spde.modal_solver
        design = problem.init_design(jax.random.key(0))
        key = jax.random.key(3)
        traj = stso.rollout(problem, design, key, save_every=1, controlled=controlled)

        dt, dV, rho = problem.dt, problem.grid.dV, problem.rho
        key_init, key_noise = jax.random.split(key)
        x = spde.initial_state(key_init)
        footprints = actuation.prepare(design["actuators"])
        states, j, noise, energy = [x], 0.0, 0.0, 0.0
        for n in range(problem.n_steps):
            if controlled:
                u = problem.controls(design["policy"], x, n * dt)
                phi = actuation.force(footprints, u, x)
            else:
                phi = jnp.zeros(spde.noise_shape)
            dw = solver.from_modal(cylindrical_increment(key_noise, n, solver.modal_shape, dt, dV))
            x = spde.step(x, n * dt, dt * phi + dw / math.sqrt(rho))
            states.append(x)
            j += cost.running((n + 1) * dt, x) * dt
            noise += jnp.sum(phi * dw) * dV
            energy += jnp.sum(phi**2) * dV * dt
        # float64 round-off of a few 9 x 9 and 7 x 7 changes of basis per step: ~1e-15 relative
        np.testing.assert_allclose(traj.states, jnp.stack(states), rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose(traj.state_cost, j, rtol=1e-11)
        np.testing.assert_allclose(traj.noise_term, noise, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(traj.energy_term, energy, rtol=1e-11, atol=1e-15)
