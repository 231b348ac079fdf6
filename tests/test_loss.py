"""Gradient estimators against finite differences (fixed noise) and their closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import small_heat_problem
from jax.scipy.special import logsumexp

import stso_jax as stso
from stso_jax.loss import girsanov_integrand, log_weights
from stso_jax.noise import cylindrical_increment

N_ROLLOUTS = 6


def _problem():
    # rho small enough that several rollouts carry weight (the check then sees the weights)
    return small_heat_problem(n_points=12, dt=0.05, horizon=0.3, rho=0.05, gain=3.0, kappa=5.0)


def _off_the_kinks(design, seed):
    """Random biases: with X_0 = 0 and zero biases every ReLU starts exactly at its kink,
    where the one-sided derivatives differ and a central difference averages them."""
    key = jax.random.key(seed)

    def jitter(path, leaf):
        if "bias" in jax.tree_util.keystr(path):
            return leaf + 0.3 * jax.random.normal(jax.random.fold_in(key, leaf.size), leaf.shape)
        return leaf

    return jax.tree_util.tree_map_with_path(jitter, design)


def _directional_check(value_fn, grad_fn, design, seed):
    """<grad, v> against the central difference of value along a random direction v."""
    leaves, tree = jax.tree.flatten(design)
    keys = jax.random.split(jax.random.key(seed), len(leaves))
    direction = jax.tree.unflatten(
        tree, [jax.random.normal(k, leaf.shape, leaf.dtype) for k, leaf in zip(keys, leaves)]
    )
    g = grad_fn(design)
    analytic = sum(jnp.vdot(a, b) for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(direction)))
    h = 1e-6
    plus = jax.tree.map(lambda p, v: p + h * v, design, direction)
    minus = jax.tree.map(lambda p, v: p - h * v, design, direction)
    numeric = (value_fn(plus) - value_fn(minus)) / (2 * h)
    np.testing.assert_allclose(analytic, numeric, rtol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("group", ["policy", "position", "width"])
def test_pathwise_gradient_equals_finite_differences(group):
    with jax.enable_x64(True):
        problem = _problem()
        design = _off_the_kinks(problem.init_design(jax.random.key(0), snap=False), 10)
        key = jax.random.key(1)

        def trajectories(d):
            return stso.batch_rollout(problem, d, key, N_ROLLOUTS)

        log_norm = logsumexp(log_weights(trajectories(design), problem.rho))

        def held_objective(d):  # the pathwise objective with its normaliser frozen at `design`
            t = trajectories(d)
            lw = log_weights(t, problem.rho)
            return jnp.sum(jnp.exp(lw - log_norm) * girsanov_integrand(t, problem.rho))

        def estimator_grad(d):
            return jax.grad(lambda d: stso.objective(trajectories(d), problem.rho, "pathwise")[0])(
                d
            )

        value, grad = _restrict(held_objective, estimator_grad, design, group)
        _directional_check(value, grad, _part(design, group), seed=2)


@pytest.mark.slow
@pytest.mark.parametrize("group", ["policy", "position", "width"])
def test_direct_gradient_equals_finite_differences(group):
    with jax.enable_x64(True):
        problem = _problem()
        design = _off_the_kinks(problem.init_design(jax.random.key(3), snap=False), 11)
        key = jax.random.key(4)

        def value(d):
            return stso.objective(
                stso.batch_rollout(problem, d, key, N_ROLLOUTS), problem.rho, "direct"
            )[0]

        value_fn, grad_fn = _restrict(value, jax.grad(value), design, group)
        _directional_check(value_fn, grad_fn, _part(design, group), seed=5)


@pytest.mark.slow
def test_likelihood_ratio_gradient_equals_its_closed_form():
    """grad = -sqrt(rho) sum_r w_r sum_n <dPhi/dTheta (X_n), dW_n> dV, states and noise fixed."""
    with jax.enable_x64(True):
        problem = _problem()
        design = problem.init_design(jax.random.key(6), snap=False)
        key = jax.random.key(7)
        rho, dt, dV = problem.rho, problem.dt, problem.grid.dV

        def lr_objective(d):
            traj = stso.batch_rollout(
                problem, d, key, N_ROLLOUTS, options=stso.RolloutOptions(score_function=True)
            )
            return stso.objective(traj, rho, "likelihood_ratio")[0]

        grad = jax.grad(lr_objective)(design)

        paths = stso.batch_rollout(
            problem, design, key, N_ROLLOUTS, options=stso.RolloutOptions(save_every=1)
        )
        weights = jax.nn.softmax(log_weights(paths, rho))
        noise_keys = jax.vmap(lambda k: jax.random.split(k)[1])(jax.random.split(key, N_ROLLOUTS))
        steps = jnp.arange(problem.n_steps)
        noise = jax.vmap(
            lambda k: jax.vmap(
                lambda n: cylindrical_increment(k, n, problem.spde.noise_shape, dt, dV)
            )(steps)
        )(noise_keys)

        def pairing(d):
            prepared = problem.actuation.prepare(d["actuators"])

            def one_path(states, dw):
                def one_step(x, n, w):
                    u = problem.controls(d["policy"], x, n * dt)
                    return jnp.sum(problem.actuation.force(prepared, u, x) * w) * dV

                return jnp.sum(jax.vmap(one_step)(states[:-1], steps, dw))

            return jnp.sum(weights * jax.vmap(one_path)(paths.states, noise))

        closed = jax.tree.map(lambda g: -np.sqrt(rho) * g, jax.grad(pairing)(design))
        for a, b in zip(jax.tree.leaves(grad), jax.tree.leaves(closed)):
            np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-10)


@pytest.mark.slow
def test_all_stso_estimators_report_the_papers_loss_value():
    problem = _problem()
    design = problem.init_design(jax.random.key(8))
    key = jax.random.key(9)
    values = {}
    for estimator in ("pathwise", "likelihood_ratio", "naive"):
        options = stso.RolloutOptions(score_function=estimator == "likelihood_ratio")
        traj = stso.batch_rollout(problem, design, key, N_ROLLOUTS, options=options)
        value, stats = stso.objective(traj, problem.rho, estimator)
        np.testing.assert_allclose(value, stats["stso_loss"], rtol=1e-4)
        values[estimator] = float(value)
        assert 1.0 <= float(stats["ess"]) <= N_ROLLOUTS
    np.testing.assert_allclose(list(values.values()), values["pathwise"], rtol=1e-4)
    # rollouts without the surrogate would give the likelihood ratio a zero gradient
    plain = stso.batch_rollout(problem, design, key, N_ROLLOUTS)
    assert plain.surrogate is None
    with pytest.raises(ValueError, match=r"RolloutOptions\(score_function=True\)"):
        stso.objective(plain, problem.rho, "likelihood_ratio")


def test_effective_sample_size_limits():
    assert float(stso.effective_sample_size(jnp.zeros(10))) == pytest.approx(10.0)
    assert float(stso.effective_sample_size(jnp.array([0.0, -1e4, -1e4]))) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="estimator"):
        stso.make_loss(_problem(), n_rollouts=2, estimator="reinforce")


def _part(design, group):
    if group == "policy":
        return design["policy"]
    return design["actuators"][group]


def _restrict(value_fn, grad_fn, design, group):
    """Value and gradient as functions of one group of the design, the rest held fixed."""

    def rebuild(part):
        if group == "policy":
            return {**design, "policy": part}
        return {**design, "actuators": {**design["actuators"], group: part}}

    return (lambda part: value_fn(rebuild(part)), lambda part: _part(grad_fn(rebuild(part)), group))


@pytest.mark.slow
def test_estimators_are_objects_named_as_the_config_names_them():
    from stso_jax.config import ESTIMATORS
    from stso_jax.loss import get_estimator

    objects = [get_estimator(name) for name in ESTIMATORS]
    assert [e.name for e in objects] == list(ESTIMATORS)
    assert [type(e) for e in objects] == [
        stso.Direct,
        stso.Pathwise,
        stso.LikelihoodRatio,
        stso.Naive,
    ]
    assert [e.score_function for e in objects] == [False, False, True, False]
    assert get_estimator(stso.Pathwise()) == stso.Pathwise() != stso.Direct()
    with pytest.raises(ValueError, match="estimator must be one of"):
        get_estimator("newton")
    problem = _problem()
    design = problem.init_design(jax.random.key(0))
    batch = stso.batch_rollout(problem, design, jax.random.key(1), 4)
    for estimator in (stso.Direct(), stso.Pathwise(), stso.Naive()):
        by_name = stso.objective(batch, problem.rho, estimator.name)
        by_object = stso.objective(batch, problem.rho, estimator)
        np.testing.assert_array_equal(by_name[0], by_object[0])
