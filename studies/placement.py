"""Study 2 — co-design vs hand placement on nagumo1d (paper fig. nagumo_comparison).

Three placements, each with the policy optimised by the same estimator, iterations and
rollouts (the problem's registered defaults); seeds 0, 1, 2:

* ``codesign`` — positions start uniformly in [0.4a, 0.6a] and are optimised with the policy;
* ``hand_even`` — fixed, evenly spread over the suppressed region S = [4, 20]: 6, 10, 14, 18
  (the centres of four equal sub-intervals);
* ``hand_entrance`` — fixed, packed at the entrance of S where the front arrives: 4, 5, 6, 7.

Reported on 1000 held-out rollouts: state cost, control effort P and mean |u| per actuator.

    .venv/bin/python studies/placement.py [--report]
"""

from __future__ import annotations

import argparse

import jax.numpy as jnp
import numpy as np
from common import RESULTS, build, evaluate, load_design, load_variants, run_variant
from figures import placement_comparison

NAME = "nagumo1d"
SEEDS = (0, 1, 2)
HAND = {"hand_even": (6.0, 10.0, 14.0, 18.0), "hand_entrance": (4.0, 5.0, 6.0, 7.0)}


def fixed_at(positions):
    def design_fn(problem, design):
        position = problem.grid.snap(jnp.asarray(positions)[:, None])
        return {**design, "actuators": {**design["actuators"], "position": position}}

    return design_fn


def run_all():
    for seed in SEEDS:
        r = run_variant("placement", "codesign", seed, NAME)
        print(f"codesign seed {seed}: J {r['eval']['J_controlled']:.2f}", flush=True)
        for variant, positions in HAND.items():
            r = run_variant(
                "placement",
                variant,
                seed,
                NAME,
                rates={"position_lr": 0.0},
                design_fn=fixed_at(positions),
            )
            print(f"{variant} seed {seed}: J {r['eval']['J_controlled']:.2f}", flush=True)


def report():
    runs = load_variants("placement")
    print(
        "| placement | seed | positions | held-out J (± s.e.) | J ratio | P "
        "| mean abs u per actuator (left to right) |"
    )
    print("|---|---|---|---|---|---|---|")
    for variant, records in runs.items():
        for r in records:
            ev = r["eval"]
            order = np.argsort(ev["positions"])
            positions = np.round(np.asarray(ev["positions"])[order], 2).tolist()
            u = np.round(np.asarray(ev["mean_abs_u"])[order], 3).tolist()
            print(
                f"| {variant} | {r['seed']} | {positions} | {ev['J_controlled']:.2f} ± "
                f"{ev['J_controlled_se']:.2f} | {ev['ratio']:.3f} | {ev['control_effort']:.3f} "
                f"| {u} |"
            )
    print()
    print("| placement | J (mean over seeds) | P | mean abs u over actuators and seeds |")
    print("|---|---|---|---|")
    for variant, records in runs.items():
        j = np.mean([r["eval"]["J_controlled"] for r in records])
        p = np.mean([r["eval"]["control_effort"] for r in records])
        u = np.mean([np.mean(r["eval"]["mean_abs_u"]) for r in records])
        print(f"| {variant} | {j:.2f} | {p:.3f} | {u:.3f} |")


def draw(seed=0):
    problem = build(NAME)
    systems = {}
    for variant in ("codesign", *HAND):
        design = load_design(RESULTS / "placement" / f"{variant}-{seed}.npz", problem)
        controlled, _ = evaluate(problem, design, 1000, save_every=1)
        systems[variant] = (controlled, np.asarray(design["actuators"]["position"])[:, 0])
    print(placement_comparison(problem, systems))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report", action="store_true")
    if not parser.parse_args().report:
        run_all()
        draw()
    report()


if __name__ == "__main__":
    main()
