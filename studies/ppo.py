"""Study — PPO (rejax) on a problem's environment view against the library's co-design.

For a problem's default run (``runs/baselines/NAME-0``, or ``--run``), PPO trains a feedback on
two fixed layouts: the co-designed actuators of that run, and evenly spaced ones on the grid
nodes that ``placement="even"`` starts from (``stso_jax.placement.even_nodes``, the layout of
``stso train NAME --set placement=even --set position_lr=0``). Its budget is the co-design's
own number of simulated steps (iterations x rollouts x steps per rollout, plus the screening of
``starts`` if the run had several), times ``--budget-fraction``; at least one PPO update (64
environments x one episode). Every policy is then scored on the same 1000 held-out noise paths
(the keys of ``stso eval``'s rollouts, evaluation seed 0): ``E[J + P/2]`` of PPO's
deterministic policy, and of the co-designed policy on its actuators, each with its standard
error, and PPO minus the co-design paired on those paths. PPO is trained from each of
``--seeds`` (default 0, 1, 2: the initialisation of its networks and its own sampling), so a
layout's result shows PPO's spread across seeds rather than one draw of it.

    .venv/bin/python studies/ppo.py --problem heat1d [--budget-fraction 1.0] [--seeds 0 1 2]
    .venv/bin/python studies/ppo.py --run runs/mine [--out ppo-mine.json]   # any run
    .venv/bin/python studies/ppo.py --problem heat1d --layouts even --overwrite  # one layout
    .venv/bin/python studies/ppo.py --report        # the table of studies/results/ppo/

Results: ``studies/results/ppo/<problem name>.json`` for ``--problem``, ``ppo-<run>.json`` in
the working directory for ``--run`` (or ``--out``; an existing file needs ``--overwrite``,
which keeps the saved results of a layout ``--layouts`` leaves out), and
printed as JSON: per layout the median over the seeds of PPO's held-out mean, and each seed's
row. A problem whose actuator count has no even layout (a 2D grid needs a
square number, 3D a cube) is trained on its co-designed actuators only.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

import stso_jax as stso
from stso_jax.baselines.env import ProblemEnv, episode_statistics
from stso_jax.baselines.ppo import make_ppo, mean_policy
from stso_jax.keys import evaluation_key
from stso_jax.placement import even_nodes
from stso_jax.rollouts import rollout_keys

RESULTS = Path(__file__).parent / "results" / "ppo"
#: the layouts PPO trains on, by --layouts name: their keys in the results
LAYOUTS = {"codesigned": "ppo_codesigned_actuators", "even": "ppo_even"}
HELD_OUT = 1000
PPO_ENVS = 64  # parallel environments: one PPO update is this many episodes


def ppo_objective(
    problem, actuators, steps: int, keys, seed: int
) -> tuple[np.ndarray, float, float]:
    """``J + P/2`` per held-out key of PPO trained from ``seed`` for ``steps`` environment
    steps on ``actuators``, the training's seconds, and the fraction of the held-out episodes' steps
    whose action the environment clipped to its bound (where a PPO episode is not the
    library's rollout of the same feedback)."""
    env = ProblemEnv(problem, actuators, observe_time=True)
    algo = make_ppo(
        env,
        total_timesteps=steps,
        eval_freq=steps,
        num_envs=PPO_ENVS,
        num_steps=problem.n_steps,
        num_minibatches=8,
        num_epochs=4,
        learning_rate=3e-4,
    )
    start = time.perf_counter()
    train_state, _ = jax.block_until_ready(jax.jit(algo.train)(jax.random.key(seed)))
    seconds = time.perf_counter() - start
    objectives, clipped = episode_statistics(env, mean_policy(algo, train_state), keys)
    return np.asarray(objectives, np.float64), seconds, float(np.mean(clipped))


def summary(samples: np.ndarray) -> dict:
    return {"mean": float(samples.mean()), "se": float(samples.std(ddof=1) / np.sqrt(samples.size))}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", default="heat1d")
    parser.add_argument("--run", help="run directory of the co-design (default runs/baselines)")
    parser.add_argument("--budget-fraction", type=float, default=1.0)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="PPO seeds")
    parser.add_argument("--out", help="results file (module docstring for the default)")
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    parser.add_argument(
        "--layouts",
        nargs="+",
        choices=sorted(LAYOUTS),
        default=sorted(LAYOUTS),
        help="the layouts to train PPO on (with --overwrite the others keep their results)",
    )
    parser.add_argument(
        "--report", action="store_true", help="only print the table of the saved results"
    )
    args = parser.parse_args()
    if args.report:
        print(report(sorted(RESULTS.glob("*.json"))))
        return
    if not 0.0 < args.budget_fraction:
        parser.error(f"--budget-fraction must be > 0, got {args.budget_fraction}")
    if min(args.seeds) < 0 or len(set(args.seeds)) < len(args.seeds):
        parser.error(f"--seeds must be distinct integers >= 0, got {args.seeds}")
    try:
        run = stso.load_run(args.run or f"runs/baselines/{args.problem}-0")
    except ValueError as error:
        parser.error(str(error))
    problem, train = run.problem, run.config.train
    if args.out:
        out = Path(args.out)
    elif args.run:
        out = Path(f"ppo-{Path(args.run).resolve().name}.json")
    else:
        out = RESULTS / f"{problem.name}.json"
    if out.exists() and not args.overwrite:
        parser.error(f"{out} exists; pass --overwrite to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)  # before hours of training
    iterations = train.iterations + (
        train.starts * train.start_iterations if train.starts > 1 else 0
    )
    budget = int(args.budget_fraction * iterations * train.rollouts * problem.n_steps)
    one_update = PPO_ENVS * problem.n_steps
    if budget < one_update:
        parser.error(
            f"--budget-fraction {args.budget_fraction:g} gives {budget} steps, less than one PPO "
            f"update ({PPO_ENVS} environments x {problem.n_steps} steps = {one_update}); it "
            f"must be >= {one_update / (iterations * train.rollouts * problem.n_steps):.3g}"
        )
    keys = rollout_keys(evaluation_key(train.seed, 0), HELD_OUT)
    codesigned = jax.device_get(run.state.design["actuators"])
    layouts = []
    if "codesigned" in args.layouts:
        layouts.append((LAYOUTS["codesigned"], codesigned))
    if "even" in args.layouts:
        try:
            position = even_nodes(problem.grid, problem.actuation.n_actuators)
            layouts.append((LAYOUTS["even"], {"position": position, "width": codesigned["width"]}))
        except ValueError as error:
            print(f"{problem.name}: no even layout ({error}); co-designed actuators only")
    codesign = _codesign_objectives(problem, run.state.design, keys)
    record = {"problem": problem.name, "budget_steps": budget, "codesign": summary(codesign)}
    if out.exists():  # --overwrite: the layouts not trained now keep their saved results
        saved = json.loads(out.read_text())
        kept = [k for k in LAYOUTS.values() if k in saved and k not in dict(layouts)]
        if kept and saved.get("budget_steps") != budget:
            parser.error(f"{out} was trained with another budget; train every layout anew")
        record.update({k: saved[k] for k in kept})
    for name, actuators in layouts:
        runs = []
        for seed in args.seeds:
            samples, seconds, clipped = ppo_objective(problem, actuators, budget, keys, seed)
            runs.append(
                {
                    "seed": seed,
                    **summary(samples),
                    "minus_codesign": summary(samples - codesign),  # paired: same noise paths
                    "seconds": seconds,
                    "clipped_fraction": clipped,
                }
            )
            paired = runs[-1]["minus_codesign"]
            print(
                f"{problem.name} {name} seed {seed}: {runs[-1]['mean']:.4g} ± "
                f"{runs[-1]['se']:.2g} (minus the co-design's {paired['mean']:+.4g} ± "
                f"{paired['se']:.2g}, paired; {seconds:.0f} s; {100 * clipped:.1f} % of its "
                "steps clipped to the action bound)",
                flush=True,
            )
        record[name] = {
            "median": float(np.median([r["mean"] for r in runs])),
            "seeds": runs,
            "positions": np.asarray(actuators["position"]).tolist(),
        }
    out.write_text(json.dumps(record, indent=1))
    print(json.dumps(record))


def report(paths) -> str:
    """The Markdown table of saved results: per layout each seed's held-out ``E[J + P/2]``
    ± its standard error, and the range of the training times."""

    def cell(entry):
        if entry is None:
            return "—"
        return " / ".join(f"{r['mean']:.4g} ± {r['se']:.2g}" for r in entry["seeds"])

    lines = [
        "| problem | budget (steps) | co-design `E[J + P/2]` | PPO seeds | PPO, co-designed "
        "actuators, per seed | PPO, even actuators, per seed | PPO training per run |",
        "|---|---|---|---|---|---|---|",
    ]
    for path in paths:
        record = json.loads(path.read_text())
        layouts = [record.get(k) for k in ("ppo_codesigned_actuators", "ppo_even")]
        if any(entry is not None and "seeds" not in entry for entry in layouts):
            continue  # a file written before PPO had seeds
        seconds = [r["seconds"] for e in layouts if e is not None for r in e["seeds"]]
        codesign = record["codesign"]
        lines.append(
            f"| {record['problem']} | {record['budget_steps'] / 1e6:.1f} M | "
            f"{codesign['mean']:.2f} ± {codesign['se']:.2f} | "
            f"{' / '.join(str(r['seed']) for r in layouts[0]['seeds'])} | {cell(layouts[0])} | "
            f"{cell(layouts[1])} | {min(seconds):.0f}–{max(seconds):.0f} s |"
        )
    return "\n".join(lines)


def _codesign_objectives(problem, design, keys) -> np.ndarray:
    """``J + P/2`` of the co-design on each of ``keys``."""
    traj = jax.jit(jax.vmap(lambda k: stso.rollout(problem, design, k)))(keys)
    return np.asarray(traj.state_cost + 0.5 * traj.energy_term, np.float64)


if __name__ == "__main__":
    main()
