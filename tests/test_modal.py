"""Rollouts in modal coordinates: the same chain as in the state's own coordinates.

Where the SPDE's step is diagonal in an orthonormal basis (the heat equation with the separable
solve) the rollout carries ``c = Q^T X`` and draws the noise as modal coefficients
(stso_jax/rollouts.py). These checks are exact identities: ``Q`` is orthogonal, and the modal
chain is the physical chain driven by the rotated increments ``Q dW``.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax import operators, problems
from stso_jax.cost import cost_support
from stso_jax.noise import cylindrical_increment
from stso_jax.policies.modal import coefficient_reader
from stso_jax.problems.heat2d import Heat2DConfig
from stso_jax.rollouts import _combine, state_coordinates
from stso_jax.solvers import SeparableImplicitSolver, SpectralImplicitSolver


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


def assert_gradient_is_the_physical_chains(problem, design, key, options, *, nonzero=False):
    """``jax.grad`` of ``J + P / 2 + 0.3 N`` (of the surrogate, with ``score_function``) of
    the modal rollout equals the physical chain's to round-off, through policy and positions
    (each leaf's gradient nonzero too, with ``nonzero``)."""
    score_function = options.score_function

    def modal(d):
        t = stso.rollout(problem, d, key, options=options)
        if score_function:
            return t.surrogate
        return t.state_cost + 0.5 * t.energy_term + 0.3 * t.noise_term

    def physical(d):
        states, j, noise, energy, surrogate = physical_chain(
            problem, d, key, score_function=score_function
        )
        j = j + problem.cost.terminal(states[-1])
        return surrogate if score_function else j + 0.5 * energy + 0.3 * noise

    got, want = jax.grad(modal)(design), jax.grad(physical)(design)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        assert np.all(np.isfinite(a)) and (not nonzero or np.abs(b).max() > 0)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * np.abs(b).max())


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

        options = stso.RolloutOptions(remat=remat, score_function=score_function)
        assert_gradient_is_the_physical_chains(problem, design, key, options)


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


def modal_policy_problem(regions=((((0.2, 0.5), (0.1, 0.4)), 1.0),)):
    """The non-square problem with a ModalMLP policy (3 x 2 modes): the policy reads its
    coefficients off the modal carry and the cost sees X only on its support's rows."""
    base = non_square_heat_problem()
    grid = base.grid
    policy = stso.ModalMLP(
        3,
        shape=grid.shape,
        boundaries=tuple(grid.boundaries),
        modes=(3, 2),
        hidden=(6,),
        use_time=True,
    )
    cost = stso.region_tracking_cost(grid, list(regions), kappa=10.0, terminal_kappa=2.0)
    return stso.Problem(base.spde, base.actuation, policy, cost, horizon=0.1, rho=4.0)


def test_modal_policy_reads_its_coefficients_off_the_carry():
    with jax.enable_x64(True):
        problem = modal_policy_problem()
        coords = state_coordinates(problem)
        solver, policy = coords.solver, problem.policy
        c = jnp.asarray(np.random.default_rng(2).normal(size=solver.modal_shape))
        np.testing.assert_allclose(
            coords.reader(c), policy.coefficients(solver.from_modal(c)), atol=1e-14
        )
        # the cost sees rows 1..4 of 9 and 0..3 of 7 (the box (0.2, 0.5) x (0.1, 0.4)), all
        # of that block: no points to pick
        support = coords.support
        assert [list(r) for r in support.rows] == [[1, 2, 3, 4], [0, 1, 2, 3]]
        assert support.points is None
        x = solver.from_modal(c)
        block = solver.from_modal(c, support.rows)
        np.testing.assert_allclose(block, x[(slice(None), *np.ix_(*support.rows))], atol=1e-14)
        full, part = problem.cost, coords.cost
        np.testing.assert_allclose(part.running(0.0, block), full.running(0.0, x), rtol=1e-13)
        np.testing.assert_allclose(part.terminal(block), full.terminal(x), rtol=1e-13)


def test_coefficient_reader_declines_a_basis_that_mixes_the_policys_modes():
    # a periodic axis: cosine and sine of one frequency share an eigenvalue, and eigh returns
    # some rotation of the pair; the rollout then forms X and projects it
    grid = stso.Grid2D(8, 6, 1.0, 0.7, ("periodic", "dirichlet"))
    matrices = [operators.second_difference_matrix(grid, k) for k in (0, 1)]
    solver = SeparableImplicitSolver(matrices, 0.01)
    policy = stso.ModalMLP(2, shape=(8, 6), boundaries=("periodic", "dirichlet"), modes=(3, 2))
    assert coefficient_reader(policy, solver.bases, solver.axis_order) is None
    dirichlet = stso.ModalMLP(2, shape=(8, 6), boundaries=("dirichlet", "dirichlet"), modes=(3, 2))
    square = stso.Grid2D(8, 6, 1.0, 0.7, "dirichlet")
    solver = SeparableImplicitSolver(
        [operators.second_difference_matrix(square, k) for k in (0, 1)], 0.01
    )
    assert coefficient_reader(dirichlet, solver.bases, solver.axis_order) is not None
    wrong_shape = stso.ModalMLP(2, shape=(6, 8), boundaries=("dirichlet",) * 2, modes=(3, 2))
    assert coefficient_reader(wrong_shape, solver.bases, solver.axis_order) is None


def test_cost_support():
    grid = stso.Grid2D(9, 7, 1.0, 0.8, "dirichlet")
    shape = (1, 9, 7)
    band = stso.region_tracking_cost(grid, [(((0.0, 1.0), (0.1, 0.4)), 1.0)], kappa=1.0)
    support = cost_support(band, shape)
    assert support.rows[0] is None  # every x row, four y rows, every node of that block
    assert list(support.rows[1]) == [0, 1, 2, 3] and support.points is None
    everywhere = stso.TrackingCost(grid, 0.0, 1.0)
    assert cost_support(everywhere, shape) is None

    class Shifted(stso.TrackingCost):  # a subclass may see the state elsewhere
        pass

    assert cost_support(Shifted(grid, 0.0, band.weight), shape) is None

    # two boxes on opposite corners, the terminal weight on a third node: the block of their
    # rows holds nodes no weight sees, so the cost takes the weighted ones
    rng = np.random.default_rng(3)
    weight = np.zeros(shape)
    weight[0, 1:3, 1:3] = rng.uniform(1, 2, (2, 2))
    weight[0, 6:8, 4:6] = rng.uniform(1, 2, (2, 2))
    terminal = np.zeros(shape)
    terminal[0, 4, 0] = 3.0
    target = rng.normal(size=shape)
    cost = stso.TrackingCost(grid, target, weight, terminal_weight=terminal)
    support = cost_support(cost, shape)
    assert [list(r) for r in support.rows] == [[1, 2, 4, 6, 7], [0, 1, 2, 4, 5]]
    assert len(support.points) == 9  # of the 25 nodes of the 5 x 5 block
    with jax.enable_x64(True):
        x = jnp.asarray(rng.normal(size=shape))
        seen = x[(slice(None), *np.ix_(*support.rows))].reshape(-1)[support.points]
        np.testing.assert_allclose(
            support.cost.running(0.0, seen), cost.running(0.0, x), rtol=1e-13
        )
        np.testing.assert_allclose(support.cost.terminal(seen), cost.terminal(x), rtol=1e-13)


def test_modal_force_vjp_is_autodiffs_under_every_batching():
    # rollouts vmapped (the footprints' cotangent summed over them in the batching rule),
    # rollouts in nested vmaps, designs vmapped as well, and one control for a batch of
    # cotangents: each against autodiff of the plain contraction
    def plain(prepared, u):
        return jnp.tensordot(u, prepared, axes=1)

    rng = np.random.default_rng(4)
    with jax.enable_x64(True):
        prepared = jnp.asarray(rng.normal(size=(3, 5, 4)))
        u = jnp.asarray(rng.normal(size=(6, 3)))
        w = jnp.asarray(rng.normal(size=(6, 5, 4)))

        def rollouts(force, prepared, u):
            return jnp.sum(jnp.sin(jax.vmap(lambda v: force(prepared, v))(u)) * w)

        def nested(force, prepared, u):
            out = jax.vmap(jax.vmap(lambda v: force(prepared, v)))(u.reshape(3, 2, 3))
            return jnp.sum(jnp.sin(out.reshape(6, 5, 4)) * w)

        def one_control(force, prepared, u):
            return jnp.sum(jnp.sin(jax.vmap(lambda s: force(prepared, u[0]) * s)(w)))

        grads = functools.partial(jax.grad, argnums=(1, 2))
        for loss in (rollouts, nested, one_control):
            got, want = grads(loss)(_combine, prepared, u), grads(loss)(plain, prepared, u)
            for a, b in zip(got, want):
                np.testing.assert_allclose(a, b, rtol=1e-12)
        designs = jnp.stack([prepared, 2.0 * prepared])
        per_design = jax.vmap(grads(rollouts), in_axes=(None, 0, None))
        for a, b in zip(per_design(_combine, designs, u), per_design(plain, designs, u)):
            np.testing.assert_allclose(a, b, rtol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("score_function", [False, True])
@pytest.mark.parametrize("remat", [False, True])
def test_modal_policy_rollout_and_gradient_are_the_physical_chains(remat, score_function):
    # two boxes, so the support's rows are not one contiguous range on either axis
    regions = ((((0.1, 0.2), (0.1, 0.2)), 1.0), (((0.6, 0.8), (0.5, 0.6)), 0.5))
    with jax.enable_x64(True):
        problem = modal_policy_problem(regions)
        coords = state_coordinates(problem)
        assert coords.reader is not None and coords.support.points is not None
        design = problem.init_design(jax.random.key(1))
        design["policy"] = jax.tree.map(lambda a: a + 0.5, design["policy"])  # u of order 1
        key = jax.random.key(5)
        options = stso.RolloutOptions(remat=remat, score_function=score_function)
        traj = stso.rollout(problem, design, key, options=options)
        states, j, noise, energy, surrogate = physical_chain(
            problem, design, key, score_function=score_function
        )
        j = j + problem.cost.terminal(states[-1])
        np.testing.assert_allclose(traj.state_cost, j, rtol=1e-11)
        np.testing.assert_allclose(traj.noise_term, noise, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(traj.energy_term, energy, rtol=1e-11, atol=1e-15)
        assert_gradient_is_the_physical_chains(problem, design, key, options, nonzero=True)
