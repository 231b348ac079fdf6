"""Physical coefficients as traced values (AbstractSPDE.bind through design["physics"]): a
rollout vmapped over diffusivities, and the gradient of the loss with respect to the
diffusivity against central finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import small_heat_problem

import stso_jax as stso


@pytest.mark.slow
def test_a_rollout_vmaps_over_diffusivities_and_the_loss_differentiates_in_one():
    with jax.enable_x64(True):
        problem = small_heat_problem(n_points=12, dt=0.05, horizon=0.3, hidden=(8,))
        design = jax.tree.map(
            lambda x: jnp.asarray(x, jnp.float64), problem.init_design(jax.random.key(0))
        )
        key = jax.random.key(1)

        def cost(eps, k=key):
            traj = stso.rollout(problem, {**design, "physics": {"diffusivity": eps}}, k)
            return traj.state_cost + 0.5 * traj.energy_term

        # at the problem's own diffusivity the bound step (eigen-solve) is the dense solve's
        # chain: equal to round-off in float64
        own = stso.rollout(problem, design, key)
        np.testing.assert_allclose(cost(0.5), own.state_cost + 0.5 * own.energy_term, rtol=1e-10)
        # vmapped over three diffusivities: each equals its own rollout, and they differ
        eps = jnp.array([0.2, 0.5, 1.0])
        batch = jax.vmap(cost)(eps)
        for e, value in zip(eps, batch):
            np.testing.assert_allclose(value, cost(float(e)), rtol=1e-12)
        assert len(set(np.round(np.asarray(batch), 6))) == 3
        # the gradient of the batch loss with respect to eps, against central differences
        # (float64, h = 1e-5: truncation ~h^2 f''' ~ 1e-10 relative, round-off ~1e-16 / h)
        keys = jax.random.split(jax.random.key(2), 4)

        def loss(e):
            return jnp.mean(jax.vmap(lambda k: cost(e, k))(keys))

        grad = jax.grad(loss)(0.5)
        h = 1e-5
        fd = (loss(0.5 + h) - loss(0.5 - h)) / (2 * h)
        np.testing.assert_allclose(grad, fd, rtol=1e-6)
        assert abs(float(grad)) > 1e-3  # the cost does depend on the diffusivity


def test_unknown_coefficients_are_refused():
    problem = small_heat_problem()
    design = problem.init_design(jax.random.key(0))
    with pytest.raises(ValueError, match="no traceable coefficient.*viscosity"):
        problem.spde.bind({"viscosity": 1.0})
    with pytest.raises(ValueError, match="names no coefficient"):
        problem.check_design({**design, "physics": {"viscosity": 1.0}})
    problem.check_design({**design, "physics": {"diffusivity": 0.3}})


def test_physics_takes_the_direct_estimator_and_no_design_optimiser():
    """The weighted estimators have no consistent gradient in the coefficients (the
    likelihood-ratio one returned exactly 0 for them), and the design optimiser steps policy
    and actuators only: both refuse a design with physics, naming it, before compiling. The
    direct estimator's loss traces with the coefficient traced (its eigen-solve was built
    with NumPy inside the trace and failed under jit unless an eager call had cached it)."""
    problem = small_heat_problem()
    design = {**problem.init_design(jax.random.key(0)), "physics": {"diffusivity": 0.3}}
    for estimator in ("pathwise", "likelihood_ratio", "naive"):
        loss = stso.make_loss(problem, n_rollouts=2, estimator=estimator, devices=1)
        with pytest.raises(ValueError, match=f"direct estimator only, got estimator '{estimator}'"):
            jax.eval_shape(loss, design, jax.random.key(1))
    jax.eval_shape(stso.make_loss(problem, n_rollouts=2, devices=1), design, jax.random.key(1))
    optimizer = stso.make_optimizer(problem.grid, actuation=problem.actuation)
    with pytest.raises(ValueError, match=r"also has 'physics'"):
        optimizer.init(design)
