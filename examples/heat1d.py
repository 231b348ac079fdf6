"""heat1d co-design with the engine directly: 400 jitted updates, then held-out evaluation."""

import jax
import numpy as np

import stso_jax as stso
from stso_jax import problems

problem = problems.build("heat1d")
key_init, key_train, key_eval = jax.random.split(jax.random.key(0), 3)
design = problem.init_design(key_init)
optimizer = stso.make_optimizer(problem.grid, stso.OptimizerConfig(position_lr=1e-2))
update = stso.make_update(problem, optimizer, n_rollouts=200)
state = optimizer.init(design)
for i in range(400):
    design, state, metrics = update(design, state, jax.random.fold_in(key_train, i))
    if i % 50 == 0:
        print(f"{i:4d}  state cost {float(metrics['state_cost_mean']):8.2f}  ess {float(metrics['ess']):5.1f}")

evaluate = jax.jit(lambda d, k, c: stso.batch_rollout(problem, d, k, 1000, controlled=c).state_cost)
controlled = np.asarray(evaluate(design, key_eval, True))
free = np.asarray(evaluate(design, key_eval, False))
print(f"held-out state cost: controlled {controlled.mean():.1f}, uncontrolled {free.mean():.1f}")
print("actuator positions:", np.round(np.asarray(design["actuators"]["position"])[:, 0], 3))
