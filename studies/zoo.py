"""Study — the zoo's default runs: co-designed against fixed, evenly spaced actuators.

For each zoo problem and seeds 0, 1, 2, two runs of ``stso train NAME --seed S`` at the
problem's defaults (its config and registered training defaults):

* ``codesign``: the default run, positions learned from the problem's initial box;
* ``even``: ``--set placement=even --set position_lr=0``: the actuators fixed at the centres of
  equal segments of the domain, as controlgym places them; same policy, budget and noise.

Each run is evaluated by the library on 1000 held-out rollouts (the run directory's
``summary.json``), so a row here is exactly what the command gives. Run directories go to
``runs/zoo/NAME-VARIANT-SEED`` (a finished one is read, not retrained); the table is printed as
Markdown.

    .venv/bin/python studies/zoo.py [--problems ks1d heat3d] [--seeds 0 1 2] [--report]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import stso_jax as stso

PROBLEMS = ("ks1d", "allen_cahn1d", "fisher_kpp1d", "cahn_hilliard1d", "cdr1d", "heat3d")
SEEDS = (0, 1, 2)
VARIANTS = {"codesign": {}, "even": {"placement": "even", "position_lr": 0.0}}
RUNS = Path("runs/zoo")


def run_one(name: str, variant: str, seed: int) -> dict:
    """The ``summary.json`` of one run, training it first unless it has completed."""
    out = RUNS / f"{name}-{variant}-{seed}"
    summary = out / "summary.json"
    if summary.exists():
        record = json.loads(summary.read_text())
        if record.get("status") == "completed":
            return record
    start = time.perf_counter()
    stso.train(
        name,
        out=out,
        seed=seed,
        force=out.exists(),
        progress=False,
        plot=variant == "codesign" and seed == 0,
        **VARIANTS[variant],
    )
    record = json.loads(summary.read_text())
    print(
        f"{name} {variant} seed {seed}: ratio {record['state_cost_ratio']:.3f} "
        f"({time.perf_counter() - start:.0f} s)",
        flush=True,
    )
    return record


def report(rows: dict) -> str:
    """A Markdown table: per problem, the held-out ratio of each seed and the median, for both
    variants."""
    lines = [
        "| problem | co-design, seeds 0/1/2 | median | even, seeds 0/1/2 | median |",
        "|---|---|---|---|---|",
    ]
    for name, variants in rows.items():
        cells = [name]
        for variant in VARIANTS:
            ratios = [r["state_cost_ratio"] for r in variants.get(variant, [])]
            cells.append(" / ".join(f"{r:.3f}" for r in ratios) or "–")
            cells.append(f"{statistics.median(ratios):.3f}" if ratios else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", nargs="+", default=PROBLEMS, choices=PROBLEMS)
    parser.add_argument("--seeds", nargs="+", type=int, default=SEEDS)
    parser.add_argument("--variants", nargs="+", default=tuple(VARIANTS), choices=VARIANTS)
    parser.add_argument("--report", action="store_true", help="only print the finished runs")
    args = parser.parse_args()
    stso.configure_devices()
    rows = {}
    for name in args.problems:
        rows[name] = {}
        for variant in args.variants:
            for seed in args.seeds:
                done = RUNS / f"{name}-{variant}-{seed}" / "summary.json"
                if args.report and not done.exists():
                    continue
                rows[name].setdefault(variant, []).append(run_one(name, variant, seed))
    print(report(rows))


if __name__ == "__main__":
    main()
