"""Comparing runs: :func:`compare_runs`, what ``stso compare`` prints.

Two ways to put runs side by side:

* from their summaries (the default): each run's held-out evaluation from the end of its
  training, on the evaluation noise of its own seed. Runs of different seeds give
  independent estimates, so two runs' difference is uncertain by both spreads over
  ``sqrt(R)``; runs of one seed share their noise, but no paired error is formed here.
* on common noise (``rollouts=R``): every run's latest design is evaluated again on one noise,
  evaluation stream ``eval_seed`` of seed 0 (disjoint from every run's training keys), rollout
  by rollout the same for every run. Differences to the first run are then paired, and their
  standard error is that of the per-rollout differences, usually far smaller than either
  cost's spread. The runs must simulate the same system (grid, state, steps, ``dt``, ``rho``);
  policies, actuators and training may differ.

Nothing is written into the runs' directories.
"""

from __future__ import annotations

import math
import os
import pathlib
import warnings

import numpy as np

from stso_jax import _checks
from stso_jax.evaluation import evaluate
from stso_jax.plotting.history import compare_convergence
from stso_jax.training.run import read_run
from stso_jax.training.run_config import RunConfig
from stso_jax.training.run_dir import RunDirectory

# what must agree for a common noise to mean the same thing in every run (fingerprint keys)
SAME_SYSTEM = ("name", "grid", "state_shape", "n_steps", "dt", "rho")


def compare_runs(
    paths,
    *,
    rollouts: int | None = None,
    eval_seed: int = 0,
    problems=None,
    progress: bool = False,
) -> dict:
    """Put the runs ``paths`` side by side, the first as the reference.

    Args:
        paths: run directories (two or more).
        rollouts: None: read each run's ``summary.json``; R: evaluate every run's latest
            design on R rollouts of one common noise (module docstring).
        eval_seed: the common noise's evaluation stream (with ``rollouts``).
        problems: with ``rollouts``, one entry per run: the Problem object a run of one was
            trained with, None for a run of a registered or referenced problem (default: all
            None).
        progress: show each evaluation's progress.
    Returns:
        ``{"mode": "summaries" | "common_noise", "runs": [...]}``, one dict per run with its
        ``path``, ``problem``, ``iterations``, ``estimator``, ``seed``, ``status`` (its
        summary's: ``completed``, ``interrupted``, ``non_finite``), held-out
        ``state_cost_controlled_mean`` / ``_std``, ``state_cost_uncontrolled_mean``,
        ``state_cost_ratio``, ``control_effort_mean`` (``P``), ``objective_mean`` (``J +
        P/2``, what training minimises) and, from its summary, ``train_seconds``; with
        common noise also ``relative_to_first`` (mean controlled state cost over the first
        run's, minus 1) and its standard error ``relative_to_first_se``, the same of the
        objective (``objective_relative_to_first``, ``_se``), and ``rollouts`` and
        ``eval_seed`` at the top; and ``config_differences`` (:func:`config_differences`).
    Raises:
        ValueError: fewer than two runs, a directory that is not a run, a run without a
            summary (summary mode) or without a checkpoint, or runs of different systems or
            whose problem is not the one they were trained on (common noise).
    """
    if isinstance(paths, (str, os.PathLike)):
        raise ValueError(f"paths must be a list of run directories, got one path: {paths!r}")
    paths = [pathlib.Path(p) for p in paths]
    if len(paths) < 2:
        raise ValueError(f"compare needs two or more run directories, got {len(paths)}")
    if rollouts is not None:
        rollouts = _checks.positive_int("rollouts", rollouts, 2)  # a standard error needs 2
    _checks.eval_seed("eval_seed", eval_seed)
    if problems is not None and rollouts is None:
        raise ValueError("problems is used with rollouts=R (summaries need no problem)")
    configs = [_run_config(path) for path in paths]
    differ = config_differences(configs)
    if rollouts is None:
        rows = [_from_summary(*pc) for pc in zip(paths, configs)]
        return {"mode": "summaries", "runs": rows, "config_differences": differ}
    problems = [None] * len(paths) if problems is None else list(problems)
    if len(problems) != len(paths):
        raise ValueError(
            f"problems must have one entry per run ({len(paths)}), got {len(problems)}"
        )
    _check_same_system(paths, configs)
    rows, costs, objectives, uncontrolled = [], [], [], None
    for path, problem in zip(paths, problems):
        holder = RunDirectory(path).in_use_by()
        run = read_run(path, problem=problem, what="compare")
        if holder is not None:
            warnings.warn(
                f"{path} is in use by {holder}: its checkpoint {run.checkpoint} (of "
                f"{run.config.train.iterations} iterations) is what is compared",
                stacklevel=2,
            )
        evaluation = evaluate(
            run.problem,
            run.design,
            rollouts=rollouts,
            seed=0,
            eval_seed=eval_seed,
            progress=progress,
        )
        costs.append(np.asarray(evaluation.controlled.state_cost, float))
        objectives.append(evaluation.controlled.objective)
        # the uncontrolled system on the same noise costs the same in every run, unless the
        # runs' problems differ where the fingerprint does not look (the cost, the noise)
        free = np.asarray(evaluation.uncontrolled.state_cost, float)
        if uncontrolled is None:
            uncontrolled = free
        elif not np.allclose(free, uncontrolled, rtol=1e-4, atol=0.0):  # float32 round-off
            why = _problem_differences(configs[0], run.config)
            fields = f"; their problems differ in {why}" if why else ""
            raise ValueError(
                f"{paths[0]} and {path} score the uncontrolled system differently on the same "
                f"noise (their costs or noise differ{fields}): common noise compares runs of "
                "one problem; compare their summaries instead (no --rollouts)"
            )
        summary = evaluation.summary()
        rows.append(
            {
                **_facts(path, run.config, run.summary),
                "iterations": int(run.state.iteration),
                **{k: summary[k] for k in _COST_KEYS},
                "objective_mean": float(np.mean(objectives[-1])),
            }
        )
    for row, cost, objective in zip(rows, costs, objectives):
        ratio, se = paired_ratio(cost, costs[0])
        row["relative_to_first"], row["relative_to_first_se"] = ratio - 1.0, se
        ratio, se = paired_ratio(objective, objectives[0])
        row["objective_relative_to_first"], row["objective_relative_to_first_se"] = ratio - 1, se
    return {
        "mode": "common_noise",
        "rollouts": rollouts,
        "eval_seed": eval_seed,
        "runs": rows,
        "config_differences": differ,
    }


def config_differences(configs: list[RunConfig]) -> dict[str, list]:
    """``{field: [its value in each run]}`` of the problem and training config fields that
    are not the same in every run (the seed, a column of its own, left out): what a
    comparison compares besides the designs, e.g. ``placement`` for a co-design against its
    even baseline, or a coefficient of two different problems. ``problem`` is the problem's
    name or file (``file.py:build``, resolved), ``problem_sha256`` the digest of that file
    the run was last checked against (its first 12 hex digits; the earlier ones of a run
    resumed after a harmless edit are in its config.json), so that two files, or one file
    edited between the runs, show too; a run of a Problem object (which has no problem config)
    is ``"a Problem object"`` under ``problem``, None under the problem fields, which are
    compared among the other runs."""
    stored = [config.to_dict() for config in configs]
    flat = [
        {
            "problem": s.get("problem_source") or s.get("problem") or "a Problem object",
            "problem_sha256": ((s.get("fingerprint") or {}).get("source_sha256") or "")[:12]
            or None,
            **_flat(s.get("problem_config") or {}),
            **_flat(s.get("train_config") or {}),
        }
        for s in stored
    ]
    # a run of a Problem object has no problem config: a problem field is compared among the
    # runs that have one (else every field of theirs would differ from its missing value)
    problem_fields = set().union(*(_flat(s.get("problem_config") or {}) for s in stored))
    has_config = [s.get("problem_config") is not None for s in stored]
    differ = {}
    for name in sorted(set().union(*flat)):
        values = [fields.get(name) for fields in flat]
        compared = [v for v, c in zip(values, has_config) if c or name not in problem_fields]
        if name != "seed" and any(v != compared[0] for v in compared[1:]):
            differ[name] = values
    return differ


def _problem_differences(a: RunConfig, b: RunConfig) -> str:
    """``"kappa: 100.0 and 500.0; ..."``: the problem config fields (and the problem or its
    file's digest) two runs differ in, what can make their uncontrolled systems differ; the
    training fields cannot."""
    dicts = [config.to_dict() for config in (a, b)]
    problem_fields = {"problem", "problem_sha256"}.union(
        *(_flat(d.get("problem_config") or {}) for d in dicts)
    )
    differ = config_differences([a, b])
    return "; ".join(
        f"{name}: {values[0]} and {values[1]}"
        for name, values in differ.items()
        if name in problem_fields
    )


def _flat(fields: dict, prefix: str = "") -> dict:
    """``{"optimizer.position_lr": 0.01, ...}`` of a config's nested dicts."""
    out = {}
    for name, value in fields.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{name}."))
        else:
            out[f"{prefix}{name}"] = value
    return out


_COST_KEYS = (
    "state_cost_controlled_mean",
    "state_cost_controlled_std",
    "state_cost_uncontrolled_mean",
    "state_cost_ratio",
    "control_effort_mean",
)


def plot_comparison(comparison: dict, path) -> pathlib.Path:
    """Draw the training curves of the compared runs (their ``metrics.csv``) into ``path``,
    each run's held-out controlled state cost of ``comparison`` as a dashed line."""
    histories, levels = [], []
    for row in comparison["runs"]:
        try:
            history = RunDirectory(row["path"]).read_metrics()
        except ValueError as error:  # a missing or damaged metrics.csv: no curve of that run
            warnings.warn(f"{error}; {row['path']} has no curve in {path}", stacklevel=2)
            continue
        histories.append((row["path"], history))
        levels.append(row["state_cost_controlled_mean"])
    return compare_convergence(histories, path, held_out=levels)


def paired_ratio(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """``mean(a) / mean(b)`` of per-rollout costs on the same noise, ``(R,)`` each, and its
    standard error by the delta method: ``sqrt(var(a - r b) / R) / mean(b)`` with
    ``r = mean(a) / mean(b)``, where the pairing shrinks ``var(a - r b)`` below
    ``var(a) + r^2 var(b)`` by the covariance of the two."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or a.ndim != 1 or a.size < 2:
        raise ValueError(f"a and b must be (R,) with R >= 2 and equal, got {a.shape}, {b.shape}")
    ratio = float(a.mean() / b.mean())
    residual = a - ratio * b
    se = float(np.std(residual, ddof=1) / math.sqrt(a.size) / abs(b.mean()))
    return ratio, se


def _run_config(path: pathlib.Path) -> RunConfig:
    run_dir = RunDirectory(path)
    if not run_dir.config.is_file():
        raise ValueError(run_dir.not_a_run())
    return RunConfig.load(run_dir.config)


def _facts(path, config: RunConfig, summary: dict) -> dict:
    train = config.train
    return {
        "path": str(path),
        "problem": summary.get("problem", config.problem),
        "estimator": train.estimator,
        "seed": train.seed,
        "train_seconds": summary.get("train_seconds"),
        "status": summary.get("status"),
    }


def _from_summary(path: pathlib.Path, config: RunConfig) -> dict:
    summary = RunDirectory(path).read_summary()
    if summary.get("state_cost_ratio") is None:
        holder = RunDirectory(path).in_use_by()
        if holder is not None:
            raise ValueError(
                f"{path} is in use by {holder} and has no held-out evaluation yet: compare it "
                "when it ends, or its latest checkpoint now on common noise (--rollouts R)"
            )
        if not RunDirectory(path).has_checkpoint():
            raise ValueError(
                f"{path} has no held-out evaluation and no checkpoint (no design of it ever "
                "had a finite loss, or it was stopped before its first): nothing to compare"
            )
        raise ValueError(
            f"{path} has no finite held-out evaluation in its summary.json (trained with "
            f"--no-eval, stopped, or diverged): evaluate it with stso plot {path}, or compare "
            "on common noise (--rollouts R)"
        )
    row = _facts(path, config, summary)
    row["iterations"] = summary["iterations"]
    row.update({k: summary.get(k) for k in _COST_KEYS})
    effort = row["control_effort_mean"]
    row["objective_mean"] = (
        None if effort is None else row["state_cost_controlled_mean"] + effort / 2
    )
    row["eval_rollouts"] = summary.get("eval_rollouts")
    return row


def _check_same_system(paths, configs) -> None:
    first = configs[0].fingerprint
    for path, config in zip(paths[1:], configs[1:]):
        other = config.fingerprint
        if first is None or other is None:
            continue  # written before runs recorded what they simulate
        differ = [k for k in SAME_SYSTEM if first.get(k) != other.get(k)]
        if differ:
            details = "; ".join(f"{k}: {first.get(k)!r} and {other.get(k)!r}" for k in differ)
            raise ValueError(
                f"{paths[0]} and {path} simulate different systems ({details}): common noise "
                "compares runs of one system; compare their summaries instead (no --rollouts)"
            )
