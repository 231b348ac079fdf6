"""Time of the exact LQ baselines per problem: the Riccati value, and its value and gradient
in the actuator parameters by ``optimal_value``'s closed-form VJP and by plain autodiff.

    python benchmarks/bench_lq.py                      # heat1d, eb1d, heat2d at their defaults
    python benchmarks/bench_lq.py --problems heat2d --rounds 9
    python benchmarks/bench_lq.py --problems heat3d --set n=10 --rounds 3   # 1000 states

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
from stso_jax.config import parse_assignment


def seconds(fn) -> float:
    start = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - start


def bench(name: str, rounds: int, overrides: dict) -> dict:
    entry = problems.get(name)
    problem = entry.build(entry.config_type(**overrides))
    start = time.perf_counter()
    model = lq_model(problem)
    model_seconds = time.perf_counter() - start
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
        "model_seconds": model_seconds,
        "median_seconds": {k: statistics.median(v) for k, v in times.items()},
        "first_call_seconds": compile_seconds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", nargs="+", default=["heat1d", "eb1d", "heat2d"])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a config field of every problem benchmarked (VALUE as JSON, else a string)",
    )
    args = parser.parse_args()
    overrides = dict(parse_assignment(item) for item in args.set)
    results = [bench(name, args.rounds, overrides) for name in args.problems]
    for r in results:
        m = r["median_seconds"]
        print(
            f"{r['problem']:8s} n={r['n_states']:4d} model {r['model_seconds']:.1f} s  "
            f"value {m['value']:.4f} s  "
            f"value+grad VJP {m['value_and_grad_vjp']:.4f} s  "
            f"autodiff {m['value_and_grad_autodiff']:.4f} s"
        )
    print(json.dumps({"machine": platform.machine(), "results": results}))


if __name__ == "__main__":
    main()
