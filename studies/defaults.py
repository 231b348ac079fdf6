"""Study 1 — each 1D problem's default run: controlled vs uncontrolled on held-out noise.

burgers1d, nagumo1d and eb1d at their default configs and registered training defaults
(iterations, rollouts, learning rates, estimator), seeds 0, 1, 2. Each run is evaluated on 1000
held-out rollouts (common noise for both systems); seed 0 also gets the paper-style figures in
``docs/figures/`` (``<problem>_contours.png``, ``<problem>_final.png``,
``<problem>_convergence.png``).

    .venv/bin/python studies/defaults.py [--report]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from common import RESULTS, build, default_rates, evaluate, save_design, summarise, train
from figures import contours, convergence, final_snapshot

import stso_jax as stso
from stso_jax import problems
from stso_jax.config import DEFAULT_ESTIMATOR

PROBLEMS = ("burgers1d", "nagumo1d", "eb1d")
SEEDS = (0, 1, 2)
TARGETS = {"burgers1d": 0.25, "nagumo1d": 0.10, "eb1d": 0.20}
FOLDER = RESULTS / "defaults"


def run_one(name, seed):
    path = FOLDER / f"{name}-{seed}.json"
    if path.exists():
        return json.loads(path.read_text())
    problem = build(name)
    defaults = problems.get(name).train_defaults
    estimator = defaults.get("estimator", DEFAULT_ESTIMATOR)
    result = train(
        problem,
        iterations=defaults["iterations"],
        rollouts=defaults["rollouts"],
        seed=seed,
        estimator=estimator,
        optimizer=stso.OptimizerConfig(**default_rates(name)),
        starts=defaults.get("starts", 1),
        start_iterations=defaults.get("start_iterations", 100),
    )
    summary = summarise(problem, result.design, 1000)
    if name == "burgers1d":  # the CFL check assumes |h| <= max_speed
        c, _ = evaluate(problem, result.design, 200, save_every=1)
        summary["max_abs_h"] = float(np.abs(c.states).max())
    record = {
        "problem": name,
        "seed": seed,
        "estimator": estimator,
        "iterations": defaults["iterations"],
        "rollouts": defaults["rollouts"],
        "seconds": result.seconds,
        "first_iteration_seconds": result.first_seconds,
        "history": {k: v.tolist() for k, v in result.history.items()},
        "eval": summary,
    }
    FOLDER.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record))
    save_design(FOLDER / f"{name}-{seed}.npz", result.design)
    if seed == 0:
        draw(name, problem, result.design, record)
    return record


def draw(name, problem, design, record):
    steps = problem.n_steps
    every = max(1, steps // 100)
    while steps % every:
        every -= 1
    controlled, uncontrolled = evaluate(problem, design, 1000, save_every=every)
    times = np.arange(controlled.states.shape[1]) * every * problem.dt
    position = np.asarray(design["actuators"]["position"])[:, 0]
    contours(name, problem, controlled, uncontrolled, times, position)
    final_snapshot(name, problem, controlled, uncontrolled, position)
    convergence(name, record["history"], record["eval"]["J_uncontrolled"])


def report():
    print(
        "| problem | seed | held-out J controlled (± s.e.) | J uncontrolled | ratio | target "
        "| P | final positions | train s/iter |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name in PROBLEMS:
        for seed in SEEDS:
            path = FOLDER / f"{name}-{seed}.json"
            if not path.exists():
                continue
            r = json.loads(path.read_text())
            ev = r["eval"]
            positions = np.round(np.sort(ev["positions"]), 3).tolist()
            print(
                f"| {name} | {seed} | {ev['J_controlled']:.4g} ± {ev['J_controlled_se']:.2g} | "
                f"{ev['J_uncontrolled']:.4g} | {ev['ratio']:.3f} | <= {TARGETS[name]} | "
                f"{ev['control_effort']:.4g} | {positions} | "
                f"{r['seconds'] / r['iterations']:.3f} |"
            )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report", action="store_true")
    parser.add_argument("--problems", nargs="*", default=PROBLEMS)
    args = parser.parse_args()
    if not args.report:
        for seed in SEEDS:
            for name in args.problems:
                r = run_one(name, seed)
                print(f"{name} seed {seed}: ratio {r['eval']['ratio']:.3f}", flush=True)
    report()


if __name__ == "__main__":
    main()
