"""A plain JAX version of the heat1d update, the baseline ``bench_update.py --baseline`` times.

What a user would write first: ``jax.random.normal`` noise per step, the dense implicit solve,
the MLP, the pathwise estimator, no rematerialisation, one device. Same workload and maths as
the engine; nothing shared with it but the problem definition.
"""

from __future__ import annotations

import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from stso_jax.problems.heat1d import build


def time_plain_update(config, n_rollouts: int, repeats: int) -> float:
    """Median milliseconds of the plain update on ``config``."""
    problem = build(config)
    grid, dt, rho = problem.grid, problem.dt, problem.rho
    inverse = jnp.asarray(problem.spde.implicit_solve.inverse, jnp.float32)
    x = jnp.asarray(grid.x, jnp.float32)
    weight = jnp.asarray(problem.cost.weight[0], jnp.float32)
    target = jnp.asarray(problem.cost.target[0], jnp.float32)
    gain, K, dV = problem.actuation.gain, problem.n_steps, grid.dV

    def loss(design, key):
        policy, actuators = design["policy"], design["actuators"]
        m = jnp.exp(
            -((x[None] - actuators["position"]) ** 2) / (2 * actuators["width"][:, None] ** 2)
        )

        def one(key):
            def step(carry, key_n):
                h, J, N, P = carry
                u = gain * problem.policy.apply(policy, h[None], 0.0)
                phi = u @ m
                dw = jnp.sqrt(dt / dV) * jax.random.normal(key_n, h.shape)
                h = inverse @ (h + dt * phi + dw / np.sqrt(rho))
                J = J + jnp.sum(weight * (h - target) ** 2) * dV * dt
                return (h, J, N + jnp.sum(phi * dw) * dV, P + jnp.sum(phi**2) * dV * dt), None

            zero = jnp.zeros(())
            (_, J, N, P), _ = jax.lax.scan(
                step, (jnp.zeros(grid.shape), zero, zero, zero), jax.random.split(key, K)
            )
            return J, N, P

        J, N, P = jax.vmap(one)(jax.random.split(key, n_rollouts))
        log_w = -rho * (J + N / np.sqrt(rho) + P / 2)
        w = jnp.exp(log_w - jax.lax.stop_gradient(jax.scipy.special.logsumexp(log_w)))
        return jnp.sum(w * (-np.sqrt(rho) * N - rho / 2 * P))

    optimizer = optax.adam(1e-3)

    @jax.jit
    def update(design, state, key):
        grads = jax.grad(loss)(design, key)
        updates, state = optimizer.update(grads, state, design)
        return optax.apply_updates(design, updates), state

    design = problem.init_design(jax.random.key(0))
    state = optimizer.init(design)
    jax.block_until_ready(update(design, state, jax.random.key(0)))
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(update(design, state, jax.random.key(i)))
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)
