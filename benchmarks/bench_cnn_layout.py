"""The heat2d policy's forward + backward pass: as the engine runs it and rollouts-minor.

    python benchmarks/bench_cnn_layout.py                 # 50 rollouts: one device's share of 100
    python benchmarks/bench_cnn_layout.py --rollouts 100

``vmap``: the library's ``CNN(stencil=True)`` on one ``(1, 25, 25)`` state, ``vmap``-ped over
rollouts, as a rollout step calls it (state layout ``(rollouts, channels, H, W)``).
``rollouts-minor``: the same network and parameters written for a batch laid out
``(channels, H, W, rollouts)``, so the 3x3 shifts and the 2x2 pools act on major axes and every
op is vectorised over the rollouts. Both are timed as ``jax.grad`` with respect to the
parameters and the state (what one step of an update's backward pass needs), after checking
that they agree. One device; medians of ``--repeats`` calls. This measures the candidate
layout of docs/results_2d.md §2; the engine does not use it yet (the policy contract is one
state per call). The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import time


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rollouts", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=100)
    return parser.parse_args(argv)


def median_us(fn, *args, repeats):
    import jax

    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return 1e6 * statistics.median(times)


def minor_conv(x, kernel, bias):
    """3x3 "SAME" correlation of ``x`` ``(c_in, H, W, R)`` -> ``(c_out, H, W, R)``."""
    import jax.numpy as jnp

    c_in, height, width, _ = x.shape
    padded = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)))
    out = [0.0] * kernel.shape[-1]
    for a, b in itertools.product(range(3), repeat=2):
        window = padded[:, a : a + height, b : b + width]
        for i in range(c_in):
            for o in range(kernel.shape[-1]):
                out[o] = out[o] + kernel[a, b, i, o] * window[i]
    return jnp.stack(out) + bias[:, None, None, None]


def minor_cnn(params, x):
    """The CNN on ``x`` ``(1, H, W, R)``: ``(n_outputs, R)``."""
    import jax
    import jax.numpy as jnp

    from stso_jax.convolution import max_pool2

    p = params["params"]
    h = x
    for name in ("Conv_0", "Conv_1"):
        h = jax.nn.relu(minor_conv(h, p[name]["kernel"], p[name]["bias"]))
        h = max_pool2(h, axes=(1, 2))
    h = jnp.transpose(h, (1, 2, 0, 3)).reshape(-1, h.shape[-1])  # flax's (H, W, C) order
    return p["Dense_0"]["kernel"].T @ h + p["Dense_0"]["bias"][:, None]


def main(argv=None):
    args = parse_args(argv)
    from stso_jax.sharding import configure_cpu_devices

    configure_cpu_devices(1)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from stso_jax import problems

    config = problems.get("heat2d").config_type()
    policy = problems.get("heat2d").build(config).policy
    states = jax.random.normal(jax.random.key(1), (args.rollouts, 1, config.n, config.n))
    params = policy.init(jax.random.key(0), states[0], 0.0)
    weights = jax.random.normal(jax.random.key(2), (args.rollouts, policy.n_outputs))

    def loss_vmap(params, states):
        return jnp.sum(jax.vmap(lambda x: policy.apply(params, x, 0.0))(states) * weights)

    def loss_minor(params, states_minor):
        return jnp.sum(minor_cnn(params, states_minor) * weights.T)

    grad_vmap = jax.jit(jax.grad(loss_vmap, argnums=(0, 1)))
    grad_minor = jax.jit(jax.grad(loss_minor, argnums=(0, 1)))
    states_minor = jnp.transpose(states, (1, 2, 3, 0))
    (gp_v, gx_v), (gp_m, gx_m) = grad_vmap(params, states), grad_minor(params, states_minor)
    for a, b in zip(jax.tree.leaves(gp_v), jax.tree.leaves(gp_m)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(gx_v, jnp.transpose(gx_m, (3, 0, 1, 2)), rtol=1e-4, atol=1e-5)

    result = {
        "rollouts": args.rollouts,
        "features": list(config.features),
        "vmap_us": median_us(grad_vmap, params, states, repeats=args.repeats),
        "rollouts_minor_us": median_us(grad_minor, params, states_minor, repeats=args.repeats),
        "jax": jax.__version__,
    }
    result["speedup"] = result["vmap_us"] / result["rollouts_minor_us"]
    print(json.dumps(result))


if __name__ == "__main__":
    main()
