"""Screening of initial designs (``TrainConfig.starts``): which start a run trains from.

Each start ``k`` (its initial design drawn from :func:`~stso_jax.keys.start_key`, start 0
being the run's own) trains ``start_iterations`` iterations with the run's ``step_fn``, so
iteration ``i`` draws the same rollouts for every start and the scores are paired; the run
then trains from the initial design of the start with the lowest :func:`screening_score`.
Used by :class:`~stso_jax.training.trainer.Trainer` (which adds progress, signals and
``starts.json``) and by the studies' training loop, so both choose the same start.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import jax
import numpy as np

from stso_jax import keys
from stso_jax.config import TrainConfig
from stso_jax.problem import Design, Problem


class Stopped(Exception):
    """``should_stop`` asked the screening to end before it had chosen a start."""


def screening_score(costs: list[float], iterations: int) -> float:
    """A start's score: the mean of its finite training state costs over the second half of
    its ``iterations`` screening iterations (:func:`screen` gives an iteration whose update the
    guard undid a NaN cost, so a start that met the guard is judged by the rest); +inf if the
    guard gave up before the end, or no cost of the second half is finite."""
    window = np.asarray(costs[iterations // 2 :], float)
    window = window[np.isfinite(window)]
    if len(costs) < iterations or window.size == 0:
        return math.inf
    return float(window.mean())


def start_design(problem: Problem, seed: int, start: int) -> Design:
    """The initial design of start ``start`` of a run with seed ``seed``."""
    return problem.init_design(keys.start_key(seed, start))


def screen(
    problem: Problem,
    config: TrainConfig,
    init_fn: Callable,
    step_fn: Callable,
    *,
    on_step: Callable[[dict], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> dict:
    """Screen ``config.starts`` starts of ``config.start_iterations`` iterations each.

    ``init_fn`` and ``step_fn`` are :func:`~stso_jax.training.core.make_train`'s (or a
    compiled ``step_fn``). ``on_step(metrics)`` is called after each iteration;
    ``should_stop()`` before each, raising :class:`Stopped` when it returns True.

    Returns:
        the report ``starts.json`` holds: ``starts``, ``start_iterations``, ``chosen`` (the
        start index), ``scores`` (one per start), ``actuators_after_screening`` (each start's
        actuator parameters after its screening, as lists) and ``seconds``.
    """
    n, count = config.start_iterations, config.starts
    clock = time.perf_counter()
    scores, actuators = [], []
    for start in range(count):
        state, costs = init_fn(start_design(problem, config.seed, start)), []
        for _ in range(n):
            if should_stop is not None and should_stop():
                raise Stopped
            state, metrics = jax.block_until_ready(step_fn(state))
            metrics = jax.device_get(metrics)
            # an undone update's cost is of a design the guard threw away (non-finite, or a
            # jump over max_cost_jump): not the start's
            undone = bool(metrics["undone"])
            costs.append(math.nan if undone else float(metrics["state_cost_mean"]))
            if on_step is not None:
                on_step(metrics)
            if int(state.skips) > config.max_skips:
                break
        scores.append(screening_score(costs, n))
        actuators.append({k: np.asarray(v).tolist() for k, v in state.design["actuators"].items()})
    return {
        "starts": count,
        "start_iterations": n,
        "chosen": int(np.argmin(scores)),
        "scores": scores,
        "actuators_after_screening": actuators,
        "seconds": time.perf_counter() - clock,
    }
