"""One small heat1d co-design run with the default estimator: the state cost halves."""

import jax
import numpy as np
import pytest

import stso_jax as stso
from stso_jax import problems
from stso_jax.problems.heat1d import Heat1DConfig


@pytest.mark.slow
def test_small_heat1d_run_lowers_the_state_cost_by_at_least_half():
    config = Heat1DConfig(n_points=32, dt=0.02, hidden=(32, 32))
    problem = problems.build("heat1d", config)
    key_design, key_train = jax.random.split(jax.random.key(0))
    design = problem.init_design(key_design)
    optimizer = stso.make_optimizer(problem.grid, stso.OptimizerConfig(position_lr=0.01))
    update = stso.make_update(problem, optimizer, n_rollouts=64)
    state = optimizer.init(design)
    costs = []
    for i in range(150):
        design, state, metrics = update(design, state, jax.random.fold_in(key_train, i))
        costs.append(float(metrics["state_cost_mean"]))
    first, last = np.mean(costs[:5]), np.mean(costs[-10:])
    assert last <= 0.5 * first, (first, last)
    # the actuators left their initial box [0.4, 0.6] towards the heated regions
    position = np.sort(np.asarray(design["actuators"]["position"])[:, 0])
    assert position[0] < 0.4 and position[-1] > 0.6
