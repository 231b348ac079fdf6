"""Rollouts: vmap equals a loop, jit equals eager, saved states, the uncontrolled mode."""

import contextlib
import io

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import small_heat_problem, tree_allclose

import stso_jax as stso
from stso_jax.rollouts import STEP_SCOPES

SAVE_1, SAVE_2 = stso.RolloutOptions(save_every=1), stso.RolloutOptions(save_every=2)


@pytest.mark.slow
def test_vmapped_rollouts_equal_a_loop_of_single_rollouts(small_problem):
    design = small_problem.init_design(jax.random.key(0))
    key = jax.random.key(1)
    batch = stso.batch_rollout(small_problem, design, key, 5)
    for r, key_r in enumerate(jax.random.split(key, 5)):
        single = stso.rollout(small_problem, design, key_r)
        tree_allclose(jax.tree.map(lambda a, r=r: a[r], batch), single, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_jit_and_eager_agree(small_problem):
    design = small_problem.init_design(jax.random.key(0))
    key = jax.random.key(2)
    eager = stso.batch_rollout(small_problem, design, key, 4, options=SAVE_2)
    jitted = jax.jit(lambda d, k: stso.batch_rollout(small_problem, d, k, 4, options=SAVE_2))(
        design, key
    )
    tree_allclose(eager, jitted, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_saved_states_cost_and_terms_are_the_quadratures_of_the_path():
    with jax.enable_x64(True):
        problem = small_heat_problem()
        design = problem.init_design(jax.random.key(0))
        traj = stso.rollout(problem, design, jax.random.key(3), options=SAVE_1)
        assert traj.states.shape == (problem.n_steps + 1, 1, 16)
        assert traj.controls.shape == (problem.n_steps, 2)
        np.testing.assert_array_equal(traj.states[0], 0.0)
        # J is the rectangle rule over X_1 .. X_K of the tracking cost
        cost = problem.cost
        j = sum(cost.running(0.0, x) * problem.dt for x in traj.states[1:])
        np.testing.assert_allclose(traj.state_cost, j, rtol=1e-12)
        # P = sum_n u_n^T M u_n dt with the footprints' Gram matrix
        m = problem.actuation.footprints(design["actuators"])
        gram = stso.gram_matrix(m, problem.grid.dV)
        p = sum(u @ gram @ u for u in traj.controls) * problem.dt
        np.testing.assert_allclose(traj.energy_term, p, rtol=1e-10)
        # the controls are the policy's output on the saved states
        u0 = problem.controls(design["policy"], traj.states[3], 3 * problem.dt)
        np.testing.assert_allclose(traj.controls[3], u0, rtol=1e-12)


def test_uncontrolled_rollout_has_zero_control_terms_and_same_noise(small_problem):
    design = small_problem.init_design(jax.random.key(0))
    key = jax.random.key(4)
    free = stso.rollout(
        small_problem, design, key, options=stso.RolloutOptions(save_every=1, controlled=False)
    )
    assert float(free.noise_term) == 0.0 and float(free.energy_term) == 0.0
    np.testing.assert_array_equal(free.controls, 0.0)
    # the uncontrolled path is the free evolution driven by the same increments
    key_init, key_noise = jax.random.split(key)
    states = stso.integrate(
        small_problem.spde, jnp.zeros((1, 16)), small_problem.n_steps, key=key_noise
    )
    np.testing.assert_allclose(free.states, states, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_remat_changes_nothing_but_memory(small_problem):
    design = small_problem.init_design(jax.random.key(0))
    loss = stso.make_loss(small_problem, n_rollouts=4, remat=False)
    loss_remat = stso.make_loss(small_problem, n_rollouts=4, remat=True)
    key = jax.random.key(5)
    g = jax.grad(lambda d: loss(d, key)[0])(design)
    g_remat = jax.grad(lambda d: loss_remat(d, key)[0])(design)
    tree_allclose(g, g_remat, rtol=1e-4, atol=1e-4)


@pytest.mark.slow
def test_noise_term_held_constant_keeps_its_value_and_the_direct_gradient(small_problem):
    # noise_term_gradient=False (what the direct estimator asks for) may change N's gradient
    # only: N's value, and the gradient of J + P/2, are those of the full rollout
    design = small_problem.init_design(jax.random.key(0))
    key = jax.random.key(6)
    full = stso.RolloutOptions(remat=True)
    held = stso.RolloutOptions(remat=True, noise_term_gradient=False)

    def noise_term(d, options):
        return stso.batch_rollout(small_problem, d, key, 4, options=options).noise_term.sum()

    def direct(d, options):
        t = stso.batch_rollout(small_problem, d, key, 4, options=options)
        return jnp.mean(t.state_cost + 0.5 * t.energy_term)

    np.testing.assert_array_equal(noise_term(design, held), noise_term(design, full))
    moved = jax.grad(noise_term)(design, full)
    assert max(float(jnp.abs(g).max()) for g in jax.tree.leaves(moved)) > 0
    still = jax.grad(noise_term)(design, held)
    assert max(float(jnp.abs(g).max()) for g in jax.tree.leaves(still)) == 0
    grads = [jax.grad(direct)(design, options) for options in (held, full)]
    tree_allclose(*grads, rtol=1e-5, atol=1e-6)
    assert not stso.Direct.noise_term_gradient
    assert stso.Pathwise.noise_term_gradient and stso.Naive.noise_term_gradient


def test_a_rematerialised_step_keeps_the_noise_only_for_an_estimator_that_needs_it(small_problem):
    # per step and rollout the backward pass keeps the state, and dW_n too where the gradient
    # differentiates N (pathwise). Direct keeps none: its value does not use N, and the cost
    # scores the carry X_n, so no step recomputes X_{n+1} from dW_n backwards
    design = small_problem.init_design(jax.random.key(0))
    key = jax.random.key(1)
    state = small_problem.spde.initial_state(jax.random.key(0)).shape
    per_step = "[" + ",".join(map(str, (small_problem.n_steps, 4, *state))) + "]"
    kept = {}
    for estimator in ("direct", "pathwise"):
        loss = stso.make_loss(small_problem, n_rollouts=4, estimator=estimator, devices=1)
        report = io.StringIO()
        with contextlib.redirect_stdout(report):
            jax.ad_checkpoint.print_saved_residuals(lambda d, loss=loss: loss(d, key)[0], design)
        kept[estimator] = sum(per_step in line for line in report.getvalue().splitlines())
    assert kept == {"direct": 1, "pathwise": 2}


def test_save_every_must_divide_the_horizon(small_problem):
    design = small_problem.init_design(jax.random.key(0))
    with pytest.raises(ValueError, match="save_every"):
        stso.rollout(
            small_problem, design, jax.random.key(0), options=stso.RolloutOptions(save_every=3)
        )
    with pytest.raises(ValueError, match="n_rollouts"):
        stso.batch_rollout(small_problem, design, jax.random.key(0), 0)


@pytest.mark.slow
def test_compiled_update_ops_carry_the_step_scopes_the_profiler_groups_by(small_problem):
    # benchmarks/profile_update.py charges op time to these scopes, forward and backward
    optimizer = stso.make_optimizer(small_problem.grid, stso.OptimizerConfig())
    update = stso.make_update(small_problem, optimizer, n_rollouts=2, jit=False, devices=1)
    design = small_problem.init_design(jax.random.key(0))
    compiled = jax.jit(update).lower(design, optimizer.init(design), jax.random.key(1)).compile()
    lines = [line for line in compiled.as_text().splitlines() if "op_name=" in line]
    for scope in STEP_SCOPES:
        assert any(f"/{scope}/" in line for line in lines), scope
    for scope in ("policy", "dynamics"):  # and the backward pass keeps them
        assert any(f"/{scope}/" in line and "transpose(" in line for line in lines), scope


@pytest.mark.slow
def test_integrate_is_the_uncontrolled_rollout_of_the_rollouts_split_key(small_problem):
    problem = small_problem
    design = problem.init_design(jax.random.key(0))
    key = jax.random.key(7)
    options = stso.RolloutOptions(controlled=False, save_every=1)
    free = stso.rollout(problem, design, key, options=options)
    key_initial, key_noise = jax.random.split(key)
    x0 = problem.spde.initial_state(key_initial)
    path = stso.integrate(problem.spde, x0, problem.n_steps, key=key_noise, rho=problem.rho)
    # float32 rounding of states of order 1 over the steps (the rollout may step in modes)
    np.testing.assert_allclose(np.asarray(free.states), np.asarray(path), atol=1e-6)
    other = stso.integrate(problem.spde, x0, problem.n_steps, key=key, rho=problem.rho)
    assert np.max(np.abs(np.asarray(other) - np.asarray(path))) > 1e-2  # another key: other noise
