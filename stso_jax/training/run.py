"""Runs by name: :func:`train` (``stso train``) and :func:`evaluate_run` (``stso eval``).

A run is a :class:`~stso_jax.config.RunConfig` trained into a run directory
(:mod:`stso_jax.training.run_dir`); after training, the final design is evaluated on held-out
noise, ``summary.json`` written and the figures drawn.
"""

from __future__ import annotations

import dataclasses
import pathlib

import jax

from stso_jax.checkpoint import Checkpoints
from stso_jax.config import RunConfig, TrainConfig, config_from_dict, config_to_dict
from stso_jax.evaluation import Evaluation, evaluate
from stso_jax.problem import Problem
from stso_jax.sharding import rollout_mesh
from stso_jax.training import keys
from stso_jax.training.core import make_train
from stso_jax.training.run_dir import RunDirectory
from stso_jax.training.trainer import Trainer, TrainResult

# Fields a resumed run may change: more iterations continue the same run (the keys of
# iteration i do not depend on the total), anything else would make it a different run.
RESUMABLE_FIELDS = ("iterations",)


def train(
    problem: str | Problem = "heat1d",
    config: TrainConfig | None = None,
    *,
    problem_config=None,
    out=None,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    evaluate_after: bool = True,
    plot: bool = True,
    callback=None,
    **overrides,
) -> TrainResult:
    """Train a registered problem by name (or a :class:`~stso_jax.problem.Problem`).

    Args:
        problem: registered name or a Problem object (then no ``config.json`` is written and
            ``problem_config`` must be None).
        config: training config; default: the problem's registered training defaults.
        problem_config: the problem's config dataclass; default: its default config.
        out: run directory (None: train in memory, no evaluation or figures).
        resume: continue the run in ``out`` from its latest checkpoint (its ``config.json``
            is the config; only ``iterations`` may be raised).
        force: overwrite an existing run in ``out``.
        progress: show a progress bar.
        evaluate_after, plot: with ``out``, evaluate the final design and draw the figures.
        callback: as :class:`~stso_jax.training.trainer.Trainer`.
        **overrides: any field of the problem config or TrainConfig by name, e.g.
            ``iterations=200, kappa=500.0``.
    Returns:
        the :class:`~stso_jax.training.trainer.TrainResult` (``summary`` set when evaluated).
    """
    run_dir = None if out is None else RunDirectory(out)
    if isinstance(problem, Problem):
        if problem_config is not None or resume:
            raise ValueError("problem_config and resume need a registered problem name")
        run_config = None
        values = {**config_to_dict(config or TrainConfig()), **overrides}
        train_config = config_from_dict(TrainConfig, values)
        built = problem
    else:
        if resume:
            if run_dir is None:
                raise ValueError("resume needs out (the run directory)")
            if config is not None or problem_config is not None:
                raise ValueError("a resumed run uses its own config.json; pass overrides only")
            run_config = resumed_config(RunConfig.load(run_dir.config), problem, overrides)
        else:
            run_config = RunConfig.default(problem)
            if problem_config is not None:
                run_config = dataclasses.replace(run_config, problem_config=problem_config)
            if config is not None:
                run_config = dataclasses.replace(run_config, train=config)
            run_config = run_config.with_overrides(overrides)
        train_config = run_config.train
        built = _registry().get(run_config.problem).build(run_config.problem_config)
    if run_dir is not None:
        run_dir.prepare(resume=resume, force=force)
        if resume:
            run_config.save(run_dir.config)
    trainer = Trainer(
        built,
        train_config,
        run_dir=None if run_dir is None else run_dir.path,
        run_config=run_config,
        progress=progress,
        callback=callback,
    )
    result = trainer.fit(resume=resume)
    if run_dir is not None and result.status == "completed" and evaluate_after:
        evaluation = evaluate(
            built,
            result.design,
            keys.evaluation_key(train_config.seed),
            train_config.eval_rollouts,
            devices=train_config.devices,
        )
        result.summary = write_evaluation(
            run_dir, built, train_config, result, evaluation, 0, train_config.devices
        )
        if plot:
            from stso_jax.plotting import plot_run

            plot_run(run_dir.path, problem=built, evaluation=evaluation, run_config=run_config)
    return result


def resumed_config(stored: RunConfig, problem: str | None, overrides: dict) -> RunConfig:
    """The stored config of a run with ``overrides``; ``ValueError`` if they change anything
    but :data:`RESUMABLE_FIELDS` (or name another problem)."""
    if problem is not None and problem != stored.problem:
        raise ValueError(f"problem must be {stored.problem!r} to resume this run, got {problem!r}")
    updated = stored.with_overrides(overrides)
    before, after = stored.to_dict(), updated.to_dict()
    for section in ("problem_config", "train_config"):
        for name, value in after[section].items():
            if value != before[section][name] and name not in RESUMABLE_FIELDS:
                raise ValueError(
                    f"{name} cannot change when resuming (the run has {before[section][name]!r}, "
                    f"got {value!r}); only {', '.join(RESUMABLE_FIELDS)} may"
                )
    return updated


def open_run(path) -> tuple[RunConfig, Problem]:
    """The config and the built problem of the run directory ``path``."""
    run_dir = RunDirectory(path)
    if not run_dir.config.exists():
        raise ValueError(f"{run_dir.path} is not a run directory (no {run_dir.config.name})")
    run_config = RunConfig.load(run_dir.config)
    return run_config, _registry().get(run_config.problem).build(run_config.problem_config)


def load_design(path, checkpoint: str | int = "latest"):
    """``(state, run_config, problem)`` of checkpoint ``"latest"``, ``"best"`` or a step."""
    run_config, problem = open_run(path)
    config = run_config.train
    # the state's structure does not depend on the devices; this process may have fewer
    init_fn, _ = make_train(problem, dataclasses.replace(config, devices=None))
    with Checkpoints(RunDirectory(path).checkpoints, keep=config.keep_checkpoints) as ckpt:
        if checkpoint == "latest":
            step = ckpt.latest_step()
        elif checkpoint == "best":
            step = ckpt.best_step()
        else:
            step = int(checkpoint)
            if step not in ckpt.all_steps():
                raise ValueError(f"checkpoint must be one of {ckpt.all_steps()}, got {step}")
        state, _ = ckpt.restore(init_fn(), step)
    return state, run_config, problem


def evaluate_run(
    path, *, rollouts: int | None = None, seed: int = 0, checkpoint: str | int = "latest"
) -> dict:
    """``stso eval``: evaluate a run's design on the evaluation stream ``seed``; writes
    ``evaluation.npz`` and ``summary.json`` and returns the summary.

    Uses every device of this process: evaluation results do not depend on the device count
    (rollout ``r`` has its own key), so a run trained on 2 devices evaluates anywhere.
    """
    state, run_config, problem = load_design(path, checkpoint)
    config = run_config.train
    n = config.eval_rollouts if rollouts is None else rollouts
    evaluation = evaluate(problem, state.design, keys.evaluation_key(config.seed, seed), n)
    history = RunDirectory(path).read_metrics() if RunDirectory(path).metrics.exists() else None
    result = TrainResult(state, history or {}, "completed", "", pathlib.Path(path))
    return write_evaluation(RunDirectory(path), problem, config, result, evaluation, seed)


def write_evaluation(
    run_dir: RunDirectory,
    problem: Problem,
    config: TrainConfig,
    result: TrainResult,
    evaluation: Evaluation,
    eval_seed: int,
    devices=None,
) -> dict:
    """Save ``evaluation.npz`` and ``summary.json`` (run facts + evaluation summary);
    ``devices`` as given to the evaluation (recorded as a count)."""
    evaluation.save(run_dir.evaluation)
    history = result.history
    summary = {
        "problem": problem.name,
        "iterations": result.iterations,
        "estimator": config.estimator,
        "seed": config.seed,
        "eval_seed": eval_seed,
        "rollouts": config.rollouts,
        "devices": rollout_mesh(devices).size,
        "platform": jax.devices()[0].platform,
        **evaluation.summary(),
    }
    entry = _registry().get(problem.name) if problem.name in _registry().names() else None
    if entry is not None and entry.metrics is not None:
        summary.update(entry.metrics(problem, evaluation))
    if len(history.get("seconds", [])):
        summary["train_seconds"] = float(history["seconds"][-1])
        summary["final_train_state_cost_mean"] = float(history["state_cost_mean"][-1])
    with Checkpoints(run_dir.checkpoints, keep=config.keep_checkpoints) as ckpt:
        summary["checkpoint_latest"] = ckpt.latest_step()
        summary["checkpoint_best"] = ckpt.best_step()
    run_dir.write_summary(summary)
    return summary


def _registry():
    # Imported on use: problem modules may import the top-level package, which imports this.
    from stso_jax import problems

    return problems
