"""Study — the zoo's default runs: co-designed against fixed, evenly spaced actuators.

For each zoo problem and seeds 0, 1, 2, two runs of ``stso train NAME --seed S`` at the
problem's defaults (its config and registered training defaults):

* ``codesign``: the default run, positions learned from the problem's initial box;
* ``even``: ``--set placement=even --set position_lr=0``: the actuators fixed at the centres of
  equal segments of the domain, as controlgym places them; same policy, budget and noise.

Each run is evaluated by the library on 1000 held-out rollouts (the run directory's
``summary.json``), so a row here is exactly what the command gives. Run directories go to
``runs/zoo/NAME-VARIANT-SEED`` (a finished one with the problem's current default config is
read, not retrained); the table is printed as Markdown.

    .venv/bin/python studies/zoo.py [--problems ks1d heat3d] [--seeds 0 1 2] [--report]
"""

from __future__ import annotations

import argparse
import importlib
import json
import re
import statistics
from pathlib import Path

from study_runs import study_run

PROBLEMS = ("ks1d", "allen_cahn1d", "fisher_kpp1d", "cahn_hilliard1d", "cdr1d", "heat3d")
SEEDS = (0, 1, 2)
VARIANTS = {"codesign": {}, "even": {"placement": "even", "position_lr": 0.0}}
RUNS = Path("runs/zoo")


def run_one(name: str, variant: str, seed: int, report_only: bool = False) -> dict:
    """The ``summary.json`` of one run, training it first unless it is current
    (``report_only``: as it is)."""
    out = RUNS / f"{name}-{variant}-{seed}"
    if report_only:
        return json.loads((out / "summary.json").read_text())
    plot = variant == "codesign" and seed == 0
    return study_run(name, out, seed=seed, overrides=VARIANTS[variant], plot=plot)


def target(name: str) -> str:
    """The held-out ratio target its module docstring states (``<= 0.25``), "–" if none."""
    doc = importlib.import_module(f"stso_jax.problems.{name}").__doc__ or ""
    found = re.search(r"Target: held-out ratio.*?``(<= [0-9.]+)``", doc, re.S)
    return found.group(1) if found else "–"


def report(rows: dict) -> str:
    """The Markdown table of docs/results_zoo.md: per problem, its target, the held-out ratio
    of each seed and the median of the finished ones for both variants ("NaN" for a run the
    guard stopped), and the even median over the co-design's."""
    lines = [
        "| problem | target | co-design, seeds 0 / 1 / 2 | median | even, seeds 0 / 1 / 2 "
        "| median | even / co-design |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, variants in rows.items():
        cells, medians = [f"`{name}`", target(name)], {}
        for variant in VARIANTS:
            ratios = [r.get("state_cost_ratio") for r in variants.get(variant, [])]
            cells.append(" / ".join("NaN" if r is None else f"{r:.3f}" for r in ratios) or "–")
            finished = [r for r in ratios if r is not None]
            medians[variant] = statistics.median(finished) if finished else None
            median = "–" if medians[variant] is None else f"{medians[variant]:.3f}"
            cells.append(f"**{median}**" if variant == "codesign" and finished else median)
        both = medians["codesign"] and medians["even"]
        cells.append(f"{medians['even'] / medians['codesign']:.1f}x" if both else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", nargs="+", default=PROBLEMS, choices=PROBLEMS)
    parser.add_argument("--seeds", nargs="+", type=int, default=SEEDS)
    parser.add_argument("--variants", nargs="+", default=tuple(VARIANTS), choices=VARIANTS)
    parser.add_argument("--report", action="store_true", help="only print the finished runs")
    args = parser.parse_args()
    rows = {}
    for name in args.problems:
        rows[name] = {}
        for variant in args.variants:
            for seed in args.seeds:
                done = RUNS / f"{name}-{variant}-{seed}" / "summary.json"
                if args.report and not done.exists():
                    continue
                record = run_one(name, variant, seed, report_only=args.report)
                rows[name].setdefault(variant, []).append(record)
    print(report(rows))


if __name__ == "__main__":
    main()
