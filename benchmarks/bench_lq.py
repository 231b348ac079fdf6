"""Time of the exact LQ baselines per problem: the Riccati value, and its value and gradient
in the actuator parameters by ``optimal_value``'s closed-form VJP and by plain autodiff.

    python benchmarks/bench_lq.py                      # heat1d, eb1d, heat2d at their defaults
    python benchmarks/bench_lq.py --problems heat2d --rounds 9

Compilation is timed apart (the first call); then ``--rounds`` rounds call the three
functions in turn (interleaved, so load from other processes hits each alike), each call
blocked until ready, and the medians are reported. Float64 (``jax.enable_x64``), at actuators
drawn off the grid nodes from ``init_design(key(123), snap=False)``. The last line printed is
one JSON object.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import jax
import jax.numpy as jnp

from stso_jax import problems
from stso_jax.baselines import lq_model, optimal_value, riccati


def seconds(fn) -> float:
    start = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - start


def bench(name: str, rounds: int) -> dict:
    problem = problems.build(name)
    model = lq_model(problem)
    with jax.enable_x64(True):
        actuators = jax.tree.map(
            lambda a: jnp.asarray(a, jnp.float64),
            problem.init_design(jax.random.key(123), snap=False)["actuators"],
        )

        def closed_form(a):
            control, gram = model.control_map(a)
            return optimal_value(model, control, 0.5 * problem.dt * gram)

        functions = {
            "value": jax.jit(lambda a: riccati(model, a).value),
            "value_and_grad_vjp": jax.jit(jax.value_and_grad(closed_form)),
            "value_and_grad_autodiff": jax.jit(
                jax.value_and_grad(lambda a: riccati(model, a).value)
            ),
        }
        compile_seconds = {k: seconds(lambda f=f: f(actuators)) for k, f in functions.items()}
        times = {k: [] for k in functions}
        for _ in range(rounds):
            for k, f in functions.items():
                times[k].append(seconds(lambda f=f: f(actuators)))
    return {
        "problem": name,
        "n_states": model.n_states,
        "n_steps": problem.n_steps,
        "eigenbasis": model.diagonal,
        "median_seconds": {k: statistics.median(v) for k, v in times.items()},
        "first_call_seconds": compile_seconds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", nargs="+", default=["heat1d", "eb1d", "heat2d"])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    results = [bench(name, args.rounds) for name in args.problems]
    for r in results:
        m = r["median_seconds"]
        print(
            f"{r['problem']:8s} n={r['n_states']:4d} value {m['value']:.4f} s  "
            f"value+grad VJP {m['value_and_grad_vjp']:.4f} s  "
            f"autodiff {m['value_and_grad_autodiff']:.4f} s"
        )
    print(json.dumps({"machine": platform.machine(), "results": results}))


if __name__ == "__main__":
    main()
