"""Study — the exact LQ baselines of the linear problems at their default configs.

For heat1d, eb1d and heat2d (default configs): the LQ optimum ``E[J + P/2]`` at the actuators
a default run starts from (``init_design(init_key(seed))``, seeds 0, 1, 2), and the LQ
co-design optimum over the positions (widths fixed, as the default training keeps them; 4
starts, the first at seed 0's actuators, 200 Adam steps each), continuous and grid-snapped,
with how long each takes: building the model, one LQR (the first call, which compiles, and
the median of 3 more), the Riccati value, its value-and-gradient by ``lq_value``'s
closed-form VJP and by plain autodiff of the recursion (medians of 5 after compiling), and
the whole co-design. The trained designs' gaps are ``lq_gaps``'s job (``stso eval``).

    .venv/bin/python studies/lq_baselines.py [--problems heat1d eb1d heat2d] [--report]

Results: ``studies/results/lq_baselines/<problem>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from common import RESULTS

from stso_jax import problems
from stso_jax.baselines import lq_codesign, lq_model, lq_value, lqr, riccati
from stso_jax.keys import init_key

PROBLEMS = ("heat1d", "eb1d", "heat2d")
SEEDS = (0, 1, 2)
STARTS, ITERATIONS = 4, 200
FOLDER = RESULTS / "lq_baselines"


def cpu_model() -> str | None:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        return None
    return None


def _seconds(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def run_one(name: str) -> dict:
    problem = problems.build(name)
    start = time.perf_counter()
    model = lq_model(problem)
    model_seconds = time.perf_counter() - start

    at_init, lqr_seconds = [], []
    for seed in SEEDS:
        actuators = problem.init_design(init_key(seed))["actuators"]
        start = time.perf_counter()
        value = lqr(problem, actuators, model=model).value
        lqr_seconds.append(time.perf_counter() - start)
        at_init.append(
            {
                "seed": seed,
                "position": np.asarray(actuators["position"]).tolist(),
                "width": np.asarray(actuators["width"]).tolist(),
                "lq_optimum": value,
            }
        )

    repeat = problem.init_design(init_key(SEEDS[0]))["actuators"]
    lqr_repeat = [_seconds(lambda: lqr(problem, repeat, model=model)) for _ in range(3)]

    with jax.enable_x64(True):
        actuators = jax.tree.map(
            lambda a: jnp.asarray(a, jnp.float64),
            problem.init_design(jax.random.key(123), snap=False)["actuators"],
        )
        value = jax.jit(lambda a: riccati(model, a).value)
        value_and_grad = jax.jit(jax.value_and_grad(lambda a: lq_value(model, a)))
        autodiff = jax.jit(jax.value_and_grad(lambda a: riccati(model, a).value))
        timings = {}
        for label, fn in (
            ("value", value),
            ("value_and_grad", value_and_grad),
            ("value_and_grad_autodiff", autodiff),
        ):
            timings[f"{label}_first"] = _seconds(lambda f=fn: jax.block_until_ready(f(actuators)))
            timings[f"{label}_median"] = float(
                np.median(
                    [_seconds(lambda f=fn: jax.block_until_ready(f(actuators))) for _ in range(5)]
                )
            )

    start = time.perf_counter()
    codesign = lq_codesign(
        problem,
        key=jax.random.key(0),
        initial=problem.init_design(init_key(SEEDS[0]))["actuators"],
        starts=STARTS,
        iterations=ITERATIONS,
        model=model,
    )
    codesign_seconds = time.perf_counter() - start
    return {
        "problem": name,
        "n_states": model.n_states,
        "n_steps": problem.n_steps,
        "n_actuators": problem.actuation.n_actuators,
        "model_in_eigenbasis": model.diagonal,
        "at_initial_actuators": at_init,
        "codesign": {**codesign.summary(), "starts": STARTS, "iterations": ITERATIONS},
        "seconds": {
            "model": model_seconds,
            "lqr_first": lqr_seconds[0],
            "lqr_median": float(np.median(lqr_repeat)),
            **timings,
            "codesign": codesign_seconds,
        },
        "machine": {
            "platform": platform.machine(),
            "cpu": cpu_model(),
            "cores": len(os.sched_getaffinity(0)),
        },
    }


def report(results: list[dict]) -> None:
    print(
        "| problem | n | LQ optimum at init (seeds 0/1/2) | LQ co-design | snapped | "
        "positions (snapped) | model s | LQR s | value s | value+grad s (autodiff) | "
        "co-design s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        s = r["seconds"]
        init = " / ".join(f"{a['lq_optimum']:.4g}" for a in r["at_initial_actuators"])
        c = r["codesign"]
        positions = np.round(np.asarray(c["snapped_position"]), 3).tolist()
        print(
            f"| {r['problem']} | {r['n_states']} | {init} | {c['value']:.4g} | "
            f"{c['snapped_value']:.4g} | {positions} | {s['model']:.2f} | "
            f"{s['lqr_median']:.2f} | {s['value_median']:.3f} | "
            f"{s['value_and_grad_median']:.3f} ({s['value_and_grad_autodiff_median']:.3f}) | "
            f"{s['codesign']:.0f} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", nargs="+", default=list(PROBLEMS), choices=PROBLEMS)
    parser.add_argument("--report", action="store_true", help="print the saved results only")
    args = parser.parse_args()
    FOLDER.mkdir(parents=True, exist_ok=True)
    results = []
    for name in args.problems:
        path = FOLDER / f"{name}.json"
        if args.report or path.exists():
            results.append(json.loads(path.read_text()))
            continue
        result = run_one(name)
        path.write_text(json.dumps(result, indent=1))
        results.append(result)
        print(json.dumps(result["seconds"]), flush=True)
    report(results)


if __name__ == "__main__":
    main()
