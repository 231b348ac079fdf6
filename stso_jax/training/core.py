"""The pure core of training: ``init_fn() -> TrainState``, ``step_fn(TrainState) -> (TrainState,
metrics)`` (purejaxrl / brax ``make_train`` style).

``step_fn`` is one jitted pure function: it derives the iteration's key from the seed and
``state.iteration`` (:mod:`stso_jax.training.keys`), applies the STSO update
(:func:`stso_jax.update.make_update`) and reports whether the new design is finite.
Everything stateful — progress, history, evaluation, checkpoints — is in
:class:`~stso_jax.training.trainer.Trainer`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from stso_jax.config import TrainConfig
from stso_jax.optim import make_optimizer
from stso_jax.problem import Design, Problem
from stso_jax.sharding import replicated, rollout_mesh
from stso_jax.training import keys
from stso_jax.update import make_update


class TrainState(NamedTuple):
    """What a checkpoint holds besides the history.

    Attributes:
        design: ``{"policy", "actuators"}`` pytree.
        opt_state: the optax state of :func:`~stso_jax.optim.make_optimizer`.
        iteration: int32 scalar, the number of updates applied so far (the next iteration).
    """

    design: Design
    opt_state: optax.OptState
    iteration: jax.Array


def make_train(
    problem: Problem, config: TrainConfig
) -> tuple[Callable[[], TrainState], Callable[[TrainState], tuple[TrainState, dict]]]:
    """``(init_fn, step_fn)`` for ``problem`` under ``config``.

    ``init_fn()`` draws the initial design from the init key; ``step_fn(state)`` runs iteration
    ``state.iteration`` with key ``train_key(seed, state.iteration)`` and returns the new state
    and the metrics of :func:`~stso_jax.update.make_update` (measured on the design *before*
    the step) plus ``position`` and ``width`` (that design's actuators) and ``design_finite``
    (the new design is free of NaN/Inf). Both place their outputs replicated on the rollout
    devices, so a fresh and a restored state run the same compiled program.
    """
    optimizer = make_optimizer(problem.grid, config.optimizer)
    update = make_update(
        problem,
        optimizer,
        n_rollouts=config.rollouts,
        estimator=config.estimator,
        remat=config.remat,
        devices=config.devices,
        jit=False,
    )
    sharding = replicated(rollout_mesh(config.devices))

    def init_fn() -> TrainState:
        # Strong dtypes (an actuator init may be weakly typed), so that the state going in
        # has the avals of the state coming out and step_fn compiles once.
        design = jax.tree.map(
            lambda x: jnp.asarray(x, x.dtype), problem.init_design(keys.init_key(config.seed))
        )
        state = TrainState(design, optimizer.init(design), jnp.zeros((), jnp.int32))
        return jax.device_put(state, sharding)

    def step_fn(state: TrainState) -> tuple[TrainState, dict]:
        key = keys.train_key(config.seed, state.iteration)
        design, opt_state, metrics = update(state.design, state.opt_state, key)
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(design)]))
        metrics = {
            **metrics,
            "position": state.design["actuators"]["position"],
            "width": state.design["actuators"]["width"],
            "design_finite": finite,
        }
        return TrainState(design, opt_state, state.iteration + 1), metrics

    return init_fn, jax.jit(step_fn, in_shardings=sharding, out_shardings=sharding)
