"""heat2d: the separable 2D solve on the problem's grid, its initial field, cost and a run.

The generic 2D checks (separable solve against the dense one on a 9 x 7 grid, every boundary)
are in tests/test_heat.py; here the problem's own SPDE is checked at its scale.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax import problems
from stso_jax.problems.heat2d import Heat2DConfig


def discrete_eigenvalue(grid, k, axis):
    h, a = grid.spacing[axis], grid.lengths[axis]
    return (4 / h**2) * np.sin(k * np.pi * h / (2 * a)) ** 2


def test_separable_sine_mode_decays_by_the_predicted_factor():
    with jax.enable_x64(True):
        problem = problems.build("heat2d", Heat2DConfig(init_amplitude=0.0))
        spde, grid = problem.spde, problem.grid
        assert isinstance(spde.implicit_solve, stso.SeparableImplicitSolver)
        k, l, n = 2, 5, 40
        x, y = grid.axes
        mode = np.outer(
            np.sin(k * np.pi * x / grid.lengths[0]), np.sin(l * np.pi * y / grid.lengths[1])
        )[None]
        states = stso.integrate(spde, jnp.asarray(mode), n)
        # the mode is an eigenvector of the 5-point Laplacian with eigenvalue -(lam_k + lam_l),
        # so each semi-implicit step multiplies it by 1 / (1 + dt eps (lam_k + lam_l)) exactly
        lam = discrete_eigenvalue(grid, k, 0) + discrete_eigenvalue(grid, l, 1)
        factor = 1 / (1 + spde.dt * spde.diffusivity * lam)
        expected = mode[None] * factor ** np.arange(n + 1)[:, None, None, None]
        np.testing.assert_allclose(states, expected, rtol=1e-10, atol=1e-14)


def test_fast_solve_equals_the_dense_solve_on_the_problem_grid():
    with jax.enable_x64(True):
        config = Heat2DConfig()
        fast = problems.build("heat2d", config).spde
        grid = fast.grid
        dense = stso.HeatEquation(grid, config.dt, diffusivity=config.diffusivity, solver="dense")
        rhs = jnp.asarray(np.random.default_rng(0).normal(size=(1, *grid.shape)))
        # both are exact solves of one well-conditioned system, cond(I - dt A) = 1 + 8 dt eps /
        # dx^2 ~ 6; float64 round-off of two 25 x 25 changes of basis is ~1e-15 relative
        np.testing.assert_allclose(fast.implicit_solve(rhs), dense.implicit_solve(rhs), atol=1e-12)


def test_random_initial_field_has_the_stated_variance_and_zero_boundary_values():
    config = Heat2DConfig()
    spde = problems.build("heat2d", config).spde
    keys = jax.random.split(jax.random.key(0), 4000)
    fields = np.asarray(jax.vmap(spde.initial_state)(keys))[:, 0]
    x, y = spde.grid.axes
    k = np.arange(1, config.init_modes + 1)
    sx2 = np.sin(np.pi * np.outer(x, k)) ** 2
    sy2 = np.sin(np.pi * np.outer(y, k)) ** 2
    variance = (config.init_amplitude / config.init_modes) ** 2 * sx2.sum(1)[:, None] * sy2.sum(1)
    # 4000 draws: the sample variance of a Gaussian has relative sd sqrt(2 / 4000) = 2.2 %;
    # allow 5 sd at the largest-variance nodes (the mean over nodes is far tighter)
    centre = variance > 0.5 * variance.max()
    np.testing.assert_allclose(fields.var(axis=0)[centre], variance[centre], rtol=0.11)
    np.testing.assert_allclose(fields.mean(axis=0), 0.0, atol=5 * np.sqrt(variance.max() / 4000))
    # a sine series vanishes on the boundary: the nearest ring of nodes is O(dx) small
    assert np.abs(fields[:, 0, :]).max() < 0.5 * np.abs(fields).max()


def test_cost_weighs_the_five_regions_with_their_targets():
    problem = problems.build("heat2d")
    cost, grid = problem.cost, problem.grid
    x, y = np.meshgrid(*grid.axes, indexing="ij")
    mask = np.asarray(cost.weight)[0] > 0
    target = np.asarray(cost.target)[0]
    centre = (np.abs(x - 0.5) <= 0.1) & (np.abs(y - 0.5) <= 0.1)
    np.testing.assert_array_equal(target[centre], 0.5)
    np.testing.assert_array_equal(target[mask & ~centre], 1.0)
    # the zero state pays kappa sum_j h_des(j)^2 dV per unit time
    zero = jnp.zeros(problem.spde.state_shape)
    expected = problem.cost.weight[0].max() * np.sum(target**2) * grid.dV
    np.testing.assert_allclose(float(cost.running(0.0, zero)), expected, rtol=1e-6)


@pytest.mark.slow
def test_affine_policy_is_affine_in_the_whole_field():
    problem = problems.build("heat2d", Heat2DConfig(n=10, policy="affine", use_time=False))
    design = problem.init_design(jax.random.key(0))
    kernel = design["policy"]["params"]["Dense_0"]["kernel"]
    assert kernel.shape == (10 * 10, 5)
    x1, x2 = jax.random.normal(jax.random.key(1), (2, 1, 10, 10))

    def u(x):
        return problem.controls(design["policy"], x, 0.0)

    # u(a x1 + (1 - a) x2) = a u(x1) + (1 - a) u(x2) for an affine map (not for the CNN's ReLU);
    # float32 sums of 100 terms of order 1 x gain 10: round-off ~1e-5
    a = 0.3
    np.testing.assert_allclose(u(a * x1 + (1 - a) * x2), a * u(x1) + (1 - a) * u(x2), atol=1e-4)
    with pytest.raises(ValueError, match="policy must be one of 'cnn', 'affine', 'modal'"):
        Heat2DConfig(policy="mlp")


def test_modal_policy_sees_the_lowest_sine_modes_of_the_field():
    config = Heat2DConfig(n=12, policy="modal", modes=3, hidden=(7,), use_time=False)
    problem = problems.build("heat2d", config)
    design = problem.init_design(jax.random.key(0))
    assert design["policy"]["params"]["Dense_0"]["kernel"].shape == (3 * 3, 7)
    # a sine mode above the third along y does not move the controls
    x = np.arange(1, 13) / 13
    high = np.outer(np.sin(4 * np.pi * x), np.sin(np.pi * x))[None]
    zero = jnp.zeros((1, 12, 12))
    np.testing.assert_allclose(
        problem.controls(design["policy"], jnp.asarray(high, jnp.float32), 0.0),
        problem.controls(design["policy"], zero, 0.0),
        atol=1e-5,
    )
    for bad, match in (({"modes": 13}, "modes"), ({"hidden": (0,)}, "hidden")):
        with pytest.raises(ValueError, match=match):
            Heat2DConfig(n=12, **bad)


@pytest.mark.slow
def test_cnn_strides_set_the_policy():
    # default (2, 1): 25 -> conv 13 -> pool 7 -> conv 7 -> pool 4, so 4 x 4 x 4 features;
    # stride 1 twice: 25 -> 25 -> 13 -> 13 -> 7
    key = jax.random.key(0)
    for strides, n_features in (((2, 1), 4 * 4 * 4), ((1, 1), 7 * 7 * 4)):
        problem = problems.build(
            "heat2d", Heat2DConfig(policy="cnn", use_time=False, strides=strides)
        )
        design = problem.init_design(key)
        assert design["policy"]["params"]["Dense_0"]["kernel"].shape == (n_features, 5)
    assert stso.RunConfig.default("heat2d").problem_config.strides == (2, 1)
    with pytest.raises(ValueError, match="strides must be an integer >= 1, got 0"):
        Heat2DConfig(strides=(0, 1))
    with pytest.raises(ValueError, match=r"strides must be two integers >= 1, got \(2,\)"):
        Heat2DConfig(strides=(2,))
    with pytest.raises(ValueError, match="strides must be two integers >= 1, got 2"):
        Heat2DConfig(strides=2)
    x = jnp.ones((1, 9, 9))
    for stencil in (True, False):
        with pytest.raises(ValueError, match="strides must be an integer >= 1, got 1.5"):
            stso.CNN(3, features=(2, 3), strides=(1.5, 1), stencil=stencil).init(key, x, 0.0)
        with pytest.raises(ValueError, match=r"one int >= 1 per layer \(2\), got 2"):
            stso.CNN(3, features=(2, 3), strides=2, stencil=stencil).init(key, x, 0.0)


@pytest.mark.slow
def test_shortened_default_run_lowers_the_state_cost():
    # the default problem and its registered estimator (direct), shortened: T = 0.5, 32
    # rollouts, 40 iterations at a policy rate of 3e-3 instead of 1e-3 (measured: 114 -> 42;
    # at 1e-3 only to 87)
    problem = problems.build("heat2d", Heat2DConfig(horizon=0.5))
    train = stso.RunConfig.default("heat2d").train
    key_design, key_train = jax.random.split(jax.random.key(0))
    design = problem.init_design(key_design)
    rates = dataclasses.replace(train.optimizer, policy_lr=3e-3)
    optimizer = stso.make_optimizer(problem.grid, rates)
    update = stso.make_update(problem, optimizer, n_rollouts=32, estimator=train.estimator)
    state = optimizer.init(design)
    costs = []
    for i in range(40):
        design, state, metrics = update(design, state, jax.random.fold_in(key_train, i))
        costs.append(float(metrics["state_cost_mean"]))
    assert np.mean(costs[-5:]) < 0.6 * np.mean(costs[:3]), costs
