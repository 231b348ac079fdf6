"""Study 4 — joint vs alternating optimisation of the policy and the actuator positions.

Same total number of updates (400), rollouts and learning rates:

* ``joint`` — every update moves the policy and the positions (the library's default);
* ``alternating`` — blocks of ``BLOCK`` updates, policy only (position rate 0) then positions
  only (policy rate 0), starting with the policy; each block starts a fresh Adam state.

On nagumo1d and eb1d (the two problems where the actuators must travel), seeds 0, 1, 2.

    .venv/bin/python studies/alternating.py [--report]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
from common import load_variants, run_variant
from figures import cost_curves

PROBLEMS = ("nagumo1d", "eb1d")
SEEDS = (0, 1, 2)
BLOCK = 50
ITERATIONS = 400  # eight blocks; the study compares schedules at one budget, not the defaults


def alternate(config):
    policy_only = dataclasses.replace(config, position_lr=0.0)
    positions_only = dataclasses.replace(config, policy_lr=0.0)
    return lambda i: policy_only if (i // BLOCK) % 2 == 0 else positions_only


def run_all():
    for seed in SEEDS:
        for name in PROBLEMS:
            r = run_variant("alternating", f"{name}-joint", seed, name, iterations=ITERATIONS)
            print(f"{name} joint seed {seed}: ratio {r['eval']['ratio']:.3f}", flush=True)
            r = run_variant(
                "alternating",
                f"{name}-alternating",
                seed,
                name,
                phase_fn=alternate,
                iterations=ITERATIONS,
            )
            print(f"{name} alternating seed {seed}: ratio {r['eval']['ratio']:.3f}", flush=True)


def report():
    runs = load_variants("alternating")
    print("| problem | schedule | held-out J ratio per seed | mean ratio | P (mean) |")
    print("|---|---|---|---|---|")
    for name in PROBLEMS:
        for schedule in ("joint", "alternating"):
            records = sorted(runs.get(f"{name}-{schedule}", []), key=lambda r: r["seed"])
            if not records:
                continue
            ratios = [r["eval"]["ratio"] for r in records]
            effort = np.mean([r["eval"]["control_effort"] for r in records])
            print(
                f"| {name} | {schedule} | {', '.join(f'{x:.3f}' for x in ratios)} | "
                f"{np.mean(ratios):.3f} | {effort:.4g} |"
            )


def draw():
    runs = load_variants("alternating")
    for name in PROBLEMS:
        subset = {k.split("-", 1)[1]: v for k, v in runs.items() if k.startswith(name)}
        print(
            cost_curves(
                subset,
                f"{name}: joint vs alternating (blocks of {BLOCK}), 3 seeds",
                f"{name}_alternating_curves.png",
            )
        )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report", action="store_true")
    if not parser.parse_args().report:
        run_all()
        draw()
    report()


if __name__ == "__main__":
    main()
