"""The heat2d CNN (``policy="cnn"``) under ``vmap``: rollouts-minor against the default layout.

    python benchmarks/bench_cnn_layout.py                 # 50 rollouts: one device's share of 100
    python benchmarks/bench_cnn_layout.py --rollouts 100
    python benchmarks/bench_cnn_layout.py --update        # also inside the whole heat2d update

``rollouts_minor``: the library's ``CNN(stencil=True)``, whose convolution stack
(``stso_jax.policies._convolution.conv_pool_stack``) has its own batching rule: under the
rollouts' ``vmap`` it runs on ``(channels, H, W, rollouts)``, forward and backward. ``vmap``:
the same network and parameters as a plain per-state function (``_convolution.features`` and
the dense layer) that ``vmap`` batches its default way, rollouts first, so the 3x3 shifts and
2x2 pools act on the minor axes.

Per call: ``jax.grad`` with respect to the parameters and the states (what one step of an
update's backward pass needs), one device, medians of ``--repeats`` calls, after checking that
both agree. ``--update`` also times the heat2d update of ``bench_update.py`` (its defaults: 100
rollouts over one device per core) with each policy, interleaved over ``--rounds``, after
checking that the metrics agree. The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rollouts", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument(
        "--update", action="store_true", help="also time the heat2d update with each layout"
    )
    parser.add_argument("--update-repeats", type=int, default=15, help="updates per timing")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved timing rounds")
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


def default_layout_cnn(params, x, strides):
    """The heat2d CNN on one state ``x`` ``(1, H, W)`` without the batching rule: ``(N,)``."""
    import jax.numpy as jnp

    from stso_jax.policies._convolution import features

    p = params["params"]
    layers = tuple((p[name]["kernel"], p[name]["bias"]) for name in ("Conv_0", "Conv_1"))
    h = jnp.ravel(jnp.moveaxis(features(x, layers, strides), 0, -1))  # flax's (H, W, C) order
    return h @ p["Dense_0"]["kernel"] + p["Dense_0"]["bias"]


def time_updates(args, bench):
    """Median ms of ``bench_update.setup``'s heat2d update ``bench`` (the library's policy)
    and of the same update with :func:`default_layout_cnn`, interleaved."""
    import jax
    import numpy as np

    from stso_jax.problem import Problem

    base = bench.problem

    class DefaultLayoutProblem(Problem):
        def controls(self, policy_params, x, t):
            strides = bench.config.strides
            return self.actuation.gain * default_layout_cnn(policy_params, x, strides)

    default = DefaultLayoutProblem(
        base.spde, base.actuation, base.policy, base.cost, horizon=base.horizon, rho=base.rho
    )
    _, default_update = bench.build_update(default, bench.n_devices)
    updates = {"vmap": default_update, "rollouts_minor": bench.update}
    inputs = (bench.design, bench.opt_state, bench.key)
    metrics = {name: update(*inputs)[2] for name, update in updates.items()}
    for a, b in zip(jax.tree.leaves(metrics["vmap"]), jax.tree.leaves(metrics["rollouts_minor"])):
        np.testing.assert_allclose(a, b, rtol=1e-3)  # costs, gradient norm: float32 sums
    times = {name: [] for name in updates}
    for _ in range(args.rounds):
        for name, update in updates.items():
            times[name].append(median_us(update, *inputs, repeats=args.update_repeats) / 1e3)
    return {
        "update_devices": bench.n_devices,
        "update_rollouts": bench.n_rollouts,
        "update_vmap_ms": statistics.median(times["vmap"]),
        "update_rollouts_minor_ms": statistics.median(times["rollouts_minor"]),
    }


def main(argv=None):
    args = parse_args(argv)
    if args.update:  # first: it configures one CPU device per core
        import bench_update

        cnn = ["--set", 'policy="cnn"', "--set", "use_time=false"]
        bench = bench_update.setup(bench_update.parse_args(["--workload", "heat2d", *cnn]))
    else:
        from stso_jax.sharding import configure_cpu_devices

        configure_cpu_devices(1)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from stso_jax import problems

    config = problems.get("heat2d").config_type(policy="cnn", use_time=False)
    policy = problems.get("heat2d").build(config).policy
    states = jax.random.normal(jax.random.key(1), (args.rollouts, 1, config.n, config.n))
    params = policy.init(jax.random.key(0), states[0], 0.0)
    weights = jax.random.normal(jax.random.key(2), (args.rollouts, policy.n_outputs))

    def loss_minor(params, states):
        return jnp.sum(jax.vmap(lambda x: policy.apply(params, x, 0.0))(states) * weights)

    def loss_vmap(params, states):
        cnn = jax.vmap(lambda x: default_layout_cnn(params, x, config.strides))
        return jnp.sum(cnn(states) * weights)

    grad_minor = jax.jit(jax.grad(loss_minor, argnums=(0, 1)))
    grad_vmap = jax.jit(jax.grad(loss_vmap, argnums=(0, 1)))
    for a, b in zip(
        jax.tree.leaves(grad_vmap(params, states)), jax.tree.leaves(grad_minor(params, states))
    ):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)

    result = {
        "rollouts": args.rollouts,
        "features": list(config.features),
        "strides": list(config.strides),
        "vmap_us": median_us(grad_vmap, params, states, repeats=args.repeats),
        "rollouts_minor_us": median_us(grad_minor, params, states, repeats=args.repeats),
        "jax": jax.__version__,
    }
    result["speedup"] = result["vmap_us"] / result["rollouts_minor_us"]
    if args.update:
        result.update(time_updates(args, bench))
        result["update_speedup"] = result["update_vmap_ms"] / result["update_rollouts_minor_ms"]
    print(json.dumps(result))


if __name__ == "__main__":
    main()
