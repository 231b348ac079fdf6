"""``summary.json``: how a run ended, its facts and its held-out evaluation; and the warnings a
held-out result or a resume on other devices calls for."""

from __future__ import annotations

import math
import platform
import types
import warnings

import jax
import numpy as np

from stso_jax.config import TrainConfig
from stso_jax.evaluation import Evaluation
from stso_jax.problem import Problem
from stso_jax.training.checkpoints import Checkpoints
from stso_jax.training.devices import rollout_device_count
from stso_jax.training.run_dir import RunDirectory


def run_summary(run_dir, problem, run_config, result, evaluation=None) -> dict:
    """``summary.json``: how the run ended, run facts, and the trained design's evaluation."""
    train = run_config.train
    summary = {
        "status": result.status,
        "message": result.message,
        "problem": problem.name,
        "iterations": result.iterations,
        "estimator": train.estimator,
        "seed": train.seed,
        "rollouts": train.rollouts,
        "devices": rollout_device_count(train.rollouts, train.devices),
        "platform": jax.devices()[0].platform,
        "host": platform.node(),
    }
    history = result.history
    if len(history.get("seconds", [])):
        summary["train_seconds"] = float(history["seconds"][-1])
        summary["final_train_state_cost_mean"] = float(history["state_cost_mean"][-1])
        summary["skipped_updates"] = int(sum(history.get("skipped", [])))
        summary["undone_updates"] = int(sum(history.get("undone", [])))
        if "grad_clip_scale" in history:  # the run clipped gradients (grad_clip)
            # the applied updates the clip scaled down (a skipped or undone one is not applied)
            clipped = zip(history["grad_clip_scale"], history.get("skipped", []))
            summary["clipped_updates"] = int(sum(v < 1.0 and not s for v, s in clipped))
    starts = run_dir.read_starts()
    if starts:
        summary["start_chosen"] = starts["chosen"]
        summary["start_scores"] = starts["scores"]
    with Checkpoints(run_dir.checkpoints, keep=train.keep_checkpoints) as ckpt:
        summary["checkpoint_latest"] = ckpt.latest_step()
        summary["checkpoint_best"] = ckpt.best_step()
    if evaluation is not None:
        summary.update(evaluation_summary(problem, run_config, evaluation, 0))
    return summary


#: what summary.json and eval-*.json say of the run besides its evaluation (run_summary,
#: evaluate_run): names a problem's metrics hook cannot take
RUN_FACTS = frozenset(
    {
        "status",
        "message",
        "problem",
        "iterations",
        "estimator",
        "seed",
        "rollouts",
        "devices",
        "platform",
        "host",
        "train_seconds",
        "final_train_state_cost_mean",
        "skipped_updates",
        "undone_updates",
        "clipped_updates",
        "start_chosen",
        "start_scores",
        "checkpoint_latest",
        "checkpoint_best",
        "checkpoint",
        "lqr",
        "path",
    }
)


def evaluation_summary(problem, run_config, evaluation: Evaluation, eval_seed: int) -> dict:
    """The evaluation's part of a summary, with what the problem's metrics hook adds: a name
    the library gives a value of its own (:data:`RUN_FACTS`, the evaluation's) is left out of
    the hook's, with a warning (it would replace the run's status or its ratio)."""
    out = {"eval_seed": eval_seed, **evaluation.summary()}
    entry = None if run_config.problem is None else run_config.entry
    if entry is not None and entry.metrics is not None:
        extra = entry.metrics(problem, evaluation)
        if not isinstance(extra, dict):
            raise TypeError(f"the problem's metrics hook must return a dict, got {extra!r}")
        taken = sorted(set(extra) & (set(out) | RUN_FACTS))
        if taken:
            warnings.warn(
                f"the problem's metrics hook returned {', '.join(map(repr, taken))}, which "
                "summary.json gives the library's own values: left out (give them other names)",
                stacklevel=2,
            )
        out.update({name: value for name, value in extra.items() if name not in taken})
    return out


def readable_summary(run_dir: RunDirectory) -> dict:
    """``summary.json``, or {} with a warning if it cannot be read (cut by a crash or an
    edit): ``stso plot`` then writes a fresh one from the checkpoint, as after a kill."""
    try:
        return run_dir.read_summary()
    except ValueError as error:
        warnings.warn(f"{error}; taken as missing", stacklevel=3)
        return {}


def session_of(run_dir, run_config, step: int, history: dict):
    """What :func:`run_summary` reads of a session that wrote no summary, from its checkpoint
    ``step`` and history."""
    completed = step >= run_config.train.iterations
    message = (
        f"completed {step} iterations"
        if completed
        else f"stopped after {step} iterations; continue with: stso train --resume {run_dir.path}"
    )
    return types.SimpleNamespace(
        status="completed" if completed else "interrupted",
        message=message,
        iterations=step,
        history=history,
    )


# The held-out ratio from which the warning leads with growth rather than poor training: a
# design that only fails to help a stable system costs a few times the uncontrolled one, a
# hundredfold is most often the controlled state growing (a dt stable without control only).
UNSTABLE_RATIO = 100.0


def warn_about_design(problem: Problem, evaluation: Evaluation, stacklevel: int) -> None:
    """Warn of a held-out result that says the design is poor however it was trained: a
    controlled state cost not below the uncontrolled one, or two actuators at one place (within
    half a node spacing on every axis of the actuation's grid, the shorter way round a
    periodic one)."""
    advice = (
        "screen several starts (starts=4), or start from evenly spaced actuators where the "
        "problem offers it (placement=even)"
    )
    if math.isfinite(evaluation.ratio) and evaluation.ratio >= UNSTABLE_RATIO:
        warnings.warn(
            f"the controlled state cost is not below the uncontrolled one (ratio "
            f"{evaluation.ratio:.3g}): most often the controlled rollouts grew far beyond the "
            "uncontrolled ones, the control driving the state where the time step is unstable, "
            "or the design diverged in training; try a smaller dt (halve it and compare the "
            "controlled cost), a smaller actuator gain, lower learning rates, or a policy "
            "that starts from zero output (zero_init_output=True)",
            stacklevel=stacklevel,
        )
    elif evaluation.ratio >= 1.0:
        warnings.warn(
            f"the controlled state cost is not below the uncontrolled one (ratio "
            f"{evaluation.ratio:.3g}): this design does worse than no control on held-out "
            f"noise; train longer or with lower learning rates, or {advice}",
            stacklevel=stacklevel,
        )
    grid = problem.actuation.grid
    lengths, spacing = np.asarray(grid.lengths), np.asarray(grid.spacing)
    position = np.asarray(evaluation.position, np.float64)
    pairs = []
    for j in range(1, len(position)):
        gap = position[:j] - position[j]
        gap = np.where(grid.periodic, gap - lengths * np.round(gap / lengths), gap)
        pairs += [(i, j) for i in np.flatnonzero(np.all(np.abs(gap) < spacing / 2, axis=1))]
    if pairs:
        named = ", ".join(f"{i} and {j}" for i, j in pairs)
        warnings.warn(
            f"actuators {named} ended at one place (less than half a node spacing apart): "
            f"together they act as one, the sign of a poor local optimum; {advice}",
            stacklevel=stacklevel,
        )


def warn_other_devices(summary: dict, train: TrainConfig) -> None:
    """Warn if this session splits the rollouts over another device count than the run's
    last one (its ``summary``): the noise is the same, the sums' rounding is not."""
    before = summary.get("devices")
    now = rollout_device_count(train.rollouts, train.devices)
    if isinstance(before, int) and before != now:
        warnings.warn(
            f"the run's last session split its rollouts over {before} device(s), this one "
            f"over {now}: the same noise, but from here on the run equals one on {before} "
            "device(s) only to float32 rounding, not bit for bit",
            stacklevel=4,
        )


NOT_FINITE = (
    "; the held-out evaluation of the final design is not finite (the design diverges on noise "
    "it was not trained on)"
)


def divergence_clause(controlled_state_cost, uncontrolled_state_cost, rollouts: str) -> str:
    """A clause for a message about non-finite rollouts, from the state costs ``(R,)`` of the
    controlled and the uncontrolled system on the same noise (``rollouts`` names them, e.g.
    "the 1000 held-out rollouts"): where the uncontrolled system blows up too, on which
    paths; "" where it is finite on every one (the design alone diverges)."""
    controlled = ~np.isfinite(np.asarray(controlled_state_cost))
    free = ~np.isfinite(np.asarray(uncontrolled_state_cost))
    c, u = int(controlled.sum()), int(free.sum())
    if not u:
        return ""
    remedy = "a smaller dt, less noise (a larger rho) or other coefficients"
    if not c:
        return (
            f"; the controlled rollouts are finite, but the uncontrolled system is not, on {u} "
            f"of {rollouts} (the same noise), so the ratio to it is not defined: the design "
            "holds noise paths on which the dynamics blow up by themselves"
        )
    alone = int((controlled & ~free).sum())
    if not alone:
        return (
            f"; where it is not finite ({c} of {rollouts}) the uncontrolled system is not "
            f"finite either, on the same noise (it blows up on {u} of them in all): the "
            "dynamics diverge on those noise paths by themselves, and other learning rates are "
            f"unlikely to help; {remedy} make them tractable"
        )
    return (
        f"; the design diverges on {alone} of {rollouts} where the uncontrolled system stays "
        f"finite, and the uncontrolled system blows up by itself on {u} (the same noise; "
        f"{remedy} would remove those)"
    )


def not_finite_evaluation(evaluation: Evaluation) -> str:
    """What a run's message adds when its final design's held-out evaluation is not finite."""
    n = np.size(evaluation.uncontrolled.state_cost)
    why = divergence_clause(
        evaluation.controlled.state_cost,
        evaluation.uncontrolled.state_cost,
        f"the {n} held-out rollouts",
    )
    return (
        f"; the held-out evaluation of the final design is not finite{why}" if why else NOT_FINITE
    )
