"""Study 5 — gradient estimators on heat1d, burgers1d, nagumo1d and eb1d.

Each problem at its default config and learning rates, its registered rollout count,
``ITERATIONS`` updates per run; pathwise, likelihood_ratio and direct with seeds 0 and 1,
naive with seed 0 (it is kept only to show its divergence). A run stops at the first NaN/Inf.
Each finished run is stored at once in ``studies/results/estimators/``, so an interrupted study
resumes where it stopped; ``--report`` prints the table from the stored runs.

    .venv/bin/python studies/estimators.py            # run what is missing
    .venv/bin/python studies/estimators.py --report
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
from common import RESULTS, build, default_rates, summarise, train
from figures import estimator_curves

import stso_jax as stso
from stso_jax import problems

PROBLEMS = ("heat1d", "burgers1d", "nagumo1d", "eb1d")
ITERATIONS = 300
RUNS = [(e, s) for s in (0, 1) for e in ("pathwise", "likelihood_ratio", "direct")] + [("naive", 0)]
FOLDER = RESULTS / "estimators"


def run_one(name, estimator, seed):
    path = FOLDER / f"{name}-{estimator}-{seed}.json"
    if path.exists():
        return json.loads(path.read_text())
    problem = build(name)
    rollouts = problems.get(name).train_defaults.get("rollouts", 100)
    result = train(
        problem,
        iterations=ITERATIONS,
        rollouts=rollouts,
        seed=seed,
        estimator=estimator,
        optimizer=stso.OptimizerConfig(**default_rates(name)),
    )
    record = {
        "problem": name,
        "estimator": estimator,
        "seed": seed,
        "iterations": ITERATIONS,
        "rollouts": rollouts,
        "seconds": result.seconds,
        "first_iteration_seconds": result.first_seconds,
        "diverged_at": result.diverged_at,
        "state_cost": result.history["state_cost_mean"].tolist(),
        "ess": result.history["ess"].tolist(),
        "eval": None if result.diverged_at is not None else summarise(problem, result.design),
    }
    FOLDER.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record))
    return record


def report():
    print(
        "| problem | estimator | seed | held-out J ratio | P | mean ESS | first J | min train J "
        "| diverged at | s/iter |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in PROBLEMS:
        for estimator, seed in RUNS:
            path = FOLDER / f"{name}-{estimator}-{seed}.json"
            if not path.exists():
                continue
            r = json.loads(path.read_text())
            ev = r["eval"]
            costs = np.asarray(r["state_cost"], dtype=float)
            finite = costs[np.isfinite(costs)]
            ratio = f"{ev['ratio']:.3f}" if ev else "—"
            effort = f"{ev['control_effort']:.4g}" if ev else "—"
            iters = len(costs)
            first = r.get("first_iteration_seconds", 0.0)
            per_iteration = (r["seconds"] - first) / max(iters - (1 if first else 0), 1)
            print(
                f"| {name} | {estimator} | {seed} | {ratio} | {effort} | "
                f"{np.nanmean(r['ess']):.1f} | {costs[0]:.4g} | {finite.min():.4g} | "
                f"{r['diverged_at'] if r['diverged_at'] is not None else '—'} | "
                f"{per_iteration:.3f} |"
            )


def draw():
    records = [
        json.loads((FOLDER / f"{name}-{e}-{s}.json").read_text())
        for name in PROBLEMS
        for e, s in RUNS
        if (FOLDER / f"{name}-{e}-{s}.json").exists()
    ]
    print(estimator_curves(records))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report", action="store_true")
    parser.add_argument("--problems", nargs="*", default=PROBLEMS)
    args = parser.parse_args()
    if args.report:
        report()
        return
    for estimator, seed in RUNS:
        for name in args.problems:
            r = run_one(name, estimator, seed)
            ratio = r["eval"]["ratio"] if r["eval"] else math.nan
            print(
                f"{name:10s} {estimator:17s} seed {seed}: ratio {ratio:.3f} "
                f"diverged {r['diverged_at']} {r['seconds']:.0f}s",
                flush=True,
            )
    draw()
    report()


if __name__ == "__main__":
    main()
