"""Study — the zoo's default runs: co-designed against fixed, evenly spaced actuators.

For each zoo problem and seeds 0, 1, 2, two runs of ``stso train NAME --seed S`` at the
problem's defaults (its config and registered training defaults):

* ``codesign``: the default run, positions learned from the problem's initial box;
* ``even``: ``--set placement=even --set position_lr=0``: the actuators fixed at the centres of
  equal segments of the domain, as controlgym places them; same policy, budget and noise.

Each run is evaluated by the library on 1000 held-out rollouts (the run directory's
``summary.json`` and ``evaluation.npz``), so a row here is exactly what the command gives. The
two runs of one seed are evaluated on the same noise (evaluation stream 0 of the seed), so
their ratio is paired: even over co-design in state cost and in the objective ``J + P/2``,
with standard errors by the delta method (``stso_jax.training.compare.paired_ratio``, as
``stso compare --rollouts`` computes them). Run directories go to ``runs/zoo/NAME-VARIANT-SEED``
(a finished one with the problem's current default config is read, not retrained); the
numbers of a run of every seed to ``studies/results/zoo/NAME.json``; the tables are printed as
Markdown.

    .venv/bin/python studies/zoo.py [--problems ks1d heat3d] [--seeds 0 1 2] [--report]
"""

from __future__ import annotations

import argparse
import importlib
import json
import re
import statistics
from pathlib import Path

import numpy as np
from study_runs import study_run

from stso_jax.evaluation import Evaluation
from stso_jax.training.compare import paired_ratio

PROBLEMS = ("ks1d", "allen_cahn1d", "fisher_kpp1d", "cahn_hilliard1d", "cdr1d", "heat3d")
SEEDS = (0, 1, 2)
VARIANTS = {"codesign": {}, "even": {"placement": "even", "position_lr": 0.0}}
RUNS = Path("runs/zoo")
RESULTS = Path(__file__).parent / "results" / "zoo"


def run_one(name: str, variant: str, seed: int) -> dict:
    """The ``summary.json`` of one run, training it first unless it is current."""
    out = RUNS / f"{name}-{variant}-{seed}"
    plot = variant == "codesign" and seed == 0
    return study_run(name, out, seed=seed, overrides=VARIANTS[variant], plot=plot)


def paired(name: str, seed: int) -> dict:
    """Even over co-design on the seed's common held-out noise: ``{"state_cost": [ratio,
    se], "objective": [ratio, se]}`` from the two runs' ``evaluation.npz``."""
    codesign, even = (
        Evaluation.load(RUNS / f"{name}-{variant}-{seed}" / "evaluation.npz")
        for variant in ("codesign", "even")
    )
    # the same noise, so the same uncontrolled rollouts (to float32 rounding)
    free = codesign.uncontrolled.state_cost, even.uncontrolled.state_cost
    if not np.allclose(*free, rtol=1e-4, atol=0.0):
        raise RuntimeError(f"{name} seed {seed}: the two runs were not evaluated on one noise")
    return {
        "state_cost": paired_ratio(even.controlled.state_cost, codesign.controlled.state_cost),
        "objective": paired_ratio(even.controlled.objective, codesign.controlled.objective),
    }


def target(name: str) -> str:
    """The held-out ratio target its module docstring states (``<= 0.25``), "–" if none."""
    doc = importlib.import_module(f"stso_jax.problems.{name}").__doc__ or ""
    found = re.search(r"Target: held-out ratio.*?``(<= [0-9.]+)``", doc, re.S)
    return found.group(1) if found else "–"


def report(rows: dict, seeds) -> str:
    """The Markdown table of docs/results_zoo.md: per problem, its target, the held-out ratio
    of each seed and the median of the finished ones for both variants ("NaN" for a run the
    guard stopped), and the even median over the co-design's."""
    named = " / ".join(map(str, seeds))
    lines = [
        f"| problem | target | co-design, seeds {named} | median | even, seeds {named} "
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


def paired_report(rows: dict, seeds) -> str:
    """The Markdown table of the paired ratios, even over co-design per seed, ``± s.e.``."""
    named = " / ".join(map(str, seeds))
    lines = [
        f"| problem | state cost, even / co-design, seeds {named} | J + P/2, even / co-design |",
        "|---|---|---|",
    ]
    for name, variants in rows.items():
        cells = [f"`{name}`"]
        for quantity in ("state_cost", "objective"):
            cells.append(
                " / ".join(
                    f"{r[quantity][0]:.3f} ± {r[quantity][1]:.3f}" if r else "–"
                    for r in variants.get("paired", [])
                )
                or "–"
            )
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", nargs="+", default=PROBLEMS, choices=PROBLEMS)
    parser.add_argument("--seeds", nargs="+", type=int, default=SEEDS)
    parser.add_argument(
        "--report", action="store_true", help="only print the saved results (every seed)"
    )
    args = parser.parse_args()
    rows = {}
    for name in args.problems:
        path = RESULTS / f"{name}.json"
        if args.report:
            if path.exists():
                rows[name] = json.loads(path.read_text())
            continue
        record = {"seeds": list(args.seeds), "paired": []}
        for seed in args.seeds:
            for variant in VARIANTS:
                summary = run_one(name, variant, seed)
                record.setdefault(variant, []).append(summary)
            finished = all(record[v][-1].get("status") == "completed" for v in VARIANTS)
            record["paired"].append(paired(name, seed) if finished else None)
        if tuple(args.seeds) == SEEDS:  # the kept results are those of every seed
            RESULTS.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(record, indent=1))
        rows[name] = record
    seeds = SEEDS if args.report else args.seeds
    print(report(rows, seeds))
    print()
    print(paired_report(rows, seeds))


if __name__ == "__main__":
    main()
