"""Study — how far the default runs of the linear problems are from the exact LQ optima.

For heat1d, eb1d and heat2d, seeds 0, 1, 2: the default run ``stso train NAME --seed S`` (its
config and registered training defaults, into ``runs/baselines/NAME-S``; a finished run is
read, not retrained), then what ``stso eval runs/baselines/NAME-S --baseline lqr`` reports:
the trained design's ``E[J + P/2]`` on 1000 held-out rollouts (evaluation stream 0) over the
exact LQ optimum at its own actuators (policy gap, paired with the LQR on the same noise) and
over the LQ co-design optimum (design gap), and the LQ-optimal positions beside the learned
ones. The LQ co-design (4 starts, the first at seed 0's trained actuators, 200 Adam steps each)
does not depend on the trained design, so it is computed once per problem and shared by the
three seeds; ``stso eval`` runs it per call. So is the best layout on grid nodes found (the
node search from the co-design's nearest nodes and from each seed's trained layout), from
which the design gap on nodes is measured.

    .venv/bin/python studies/baselines.py [--problems heat1d eb1d heat2d] [--report]
    .venv/bin/python studies/baselines.py --problems eb1d --set use_time=true

``--set FIELD=JSON`` changes the defaults (the runs go to ``runs/baselines/NAME-FIELD=VALUE-S``,
the results to ``NAME-FIELD=VALUE.json``), to measure what a default that misses a target
needs.

Results: ``studies/results/baselines/<problem>.json``; the table is printed as Markdown.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import jax
import numpy as np
from study_runs import study_run

import stso_jax as stso
from stso_jax.baselines import lq_codesign, lq_gaps, lq_model, node_search
from stso_jax.baselines.codesign import CodesignResult
from stso_jax.keys import evaluation_key

PROBLEMS = ("heat1d", "eb1d", "heat2d")
SEEDS = (0, 1, 2)
RUNS = Path("runs/baselines")
RESULTS = Path(__file__).parent / "results" / "baselines"
# overrides that leave the LQ problem (dynamics, cost, actuator footprints) as it is
POLICY_FIELDS = {"use_time", "policy", "hidden", "features", "strides", "init_low", "init_high"}
POLICY_FIELDS |= {"iterations", "rollouts", "estimator", "policy_lr", "position_lr"}
POLICY_FIELDS |= {"starts", "start_iterations", "modes", "lr_schedule"}


def trained_run(name: str, seed: int, overrides: dict, tag: str):
    """The run of ``name`` and ``seed`` at the defaults changed by ``overrides`` (trained first
    unless current)."""
    out = RUNS / f"{name}{tag}-{seed}"
    study_run(name, out, seed=seed, overrides=overrides)
    return stso.load_run(out)


def study(name: str, overrides: dict, tag: str) -> dict:
    runs = [trained_run(name, seed, overrides, tag) for seed in SEEDS]
    problem = runs[0].problem
    model = lq_model(problem)
    defaults = RESULTS / f"{name}.json"
    start = time.perf_counter()
    if set(overrides) <= POLICY_FIELDS and defaults.exists():
        # only the policy or its training changed: the LQ problem, hence its co-design optimum,
        # is the defaults' (a heat2d co-design takes minutes)
        previous = json.loads(defaults.read_text())["codesign"]
        if "node_value" not in previous:  # stored before the search on nodes existed
            found = node_search(
                problem,
                {"position": np.asarray(previous["snapped_position"]), "width": previous["width"]},
                model=model,
            )
            previous["node_position"], previous["node_value"] = found[0].tolist(), found[1]
        codesign = CodesignResult(
            **{k: np.asarray(v) if isinstance(v, list) else v for k, v in previous.items()},
            history=np.empty((len(previous["start_values"]), 0)),
        )
    else:
        codesign = lq_codesign(
            problem,
            key=jax.random.key(0),
            initial=jax.device_get(runs[0].state.design["actuators"]),
            starts=4,
            iterations=200,
            model=model,
        )
    # one best layout on nodes for the three seeds: searched from each trained layout too
    found = [(codesign.node_position, codesign.node_value)]
    found += [node_search(problem, run.state.design["actuators"], model=model) for run in runs]
    node_position, node_value = min(found, key=lambda pair: pair[1])
    codesign = dataclasses.replace(codesign, node_position=node_position, node_value=node_value)
    codesign_seconds = time.perf_counter() - start
    seeds = []
    for seed, run in zip(SEEDS, runs):
        gaps = lq_gaps(
            problem,
            run.state.design,
            key=evaluation_key(run.config.train.seed, 0),
            rollouts=1000,
            codesign=codesign,
            model=model,
        )
        gaps["seed"] = seed
        gaps["held_out_ratio"] = run.summary["state_cost_ratio"]
        seeds.append(gaps)
        print(
            f"{name} seed {seed}: policy gap "
            f"{_gap(gaps['policy_gap_paired'], gaps['policy_gap_paired_se'])}, design gap "
            f"{_gap(gaps['design_gap_paired'], gaps['design_gap_paired_se'])}",
            flush=True,
        )
    record = {
        "problem": name,
        "overrides": overrides,
        "seeds": seeds,
        "codesign": codesign.summary(),
        "codesign_seconds": codesign_seconds,
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}{tag}.json").write_text(json.dumps(record, indent=1, default=float))
    return record


def _positions(values) -> str:
    array = np.asarray(values, dtype=float)
    if array.shape[-1] == 1:
        return ", ".join(f"{p:.3f}" for p in sorted(array[:, 0]))
    return "; ".join(f"({', '.join(f'{c:.2f}' for c in p)})" for p in sorted(map(tuple, array)))


def _gap(value: float, se: float) -> str:
    return f"{100 * value:+.2f} % ± {100 * se:.2f}"


def report(records: list[dict]) -> str:
    lines = [
        "| problem | seed | held-out ratio | policy gap | design gap | design gap on nodes "
        "| learned positions |",
        "|---|---|---|---|---|---|---|",
    ]
    for record in records:
        label = record["problem"] + "".join(
            f" {k}={v}" for k, v in record.get("overrides", {}).items()
        )
        for row in record["seeds"]:
            policy = _gap(row["policy_gap_paired"], row["policy_gap_paired_se"])
            design = _gap(row["design_gap_paired"], row["design_gap_paired_se"])
            nodes = _gap(row["design_gap_nodes_paired"], row["design_gap_nodes_paired_se"])
            lines.append(
                f"| {label} | {row['seed']} | {row['held_out_ratio']:.3f} | {policy} | {design} | "
                f"{nodes} | {_positions(row['actuator_positions'])} |"
            )
    lines += [
        "",
        "| problem | LQ co-design optimum | its positions (snapped) | best on nodes found "
        "| its positions |",
        "|---|---|---|---|---|",
    ]
    for record in records:
        codesign = record["codesign"]
        lines.append(
            f"| {record['problem']} | {codesign['value']:.4g} | "
            f"{_positions(codesign['snapped_position'])} | {codesign['node_value']:.4g} | "
            f"{_positions(codesign['node_position'])} |"
        )
    return "\n".join(lines)


def _assignment(text: str) -> tuple[str, object]:
    field, _, value = text.partition("=")
    return field, json.loads(value)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", nargs="+", default=PROBLEMS, choices=PROBLEMS)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=JSON",
        help="a change of the defaults (e.g. use_time=true); its runs and results get a tag",
    )
    parser.add_argument("--report", action="store_true", help="only print the saved results")
    args = parser.parse_args()
    overrides = dict(_assignment(text) for text in args.set)
    tag = "".join(f"-{k}={v}" for k, v in overrides.items())
    # before any JAX operation (loading a finished run is one), so that the runs trained
    # here split their rollouts over the cores as stso train does
    stso.configure_devices(math.gcd(*(stso.RunConfig.default(n).train.rollouts for n in PROBLEMS)))
    records = []
    for name in args.problems:
        path = RESULTS / f"{name}{tag}.json"
        if args.report:
            if path.exists():
                records.append(json.loads(path.read_text()))
            continue
        records.append(study(name, overrides, tag))
    print(report(records))


if __name__ == "__main__":
    main()
