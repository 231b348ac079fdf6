"""The pure core of training: ``init_fn() -> TrainState``, ``step_fn(TrainState) -> (TrainState,
metrics)`` (purejaxrl / brax ``make_train`` style).

``step_fn`` is one jitted pure function: it derives the iteration's key from the seed and
``state.iteration`` (:mod:`stso_jax.keys`), applies the STSO update with the learning
rates scaled by ``state.lr_scale`` and the ``lr_schedule`` factor of the iteration, and
guards against bad updates, halving the learning-rate scale each time it intervenes (it grows
back by ``lr_recovery`` per accepted update, up to 1):

* the design's rollouts went bad — its loss or mean state cost is not finite, or the mean
  state cost exceeds ``max_cost_jump`` times its running average (an exponential average over
  the accepted iterations) — so the last update made a design worse than any before it: that
  update is undone (design and optimizer state go back to ``state.fallback_*``, the state the
  last applied update started from, with the sub-cell progress of the virtual actuator
  positions dropped, :func:`~stso_jax.optim.drop_subcell_progress`, so that the next step does
  not at once repeat an actuator's jump to the next node);
* the gradient or the updated design is not finite: the update is skipped (the design, whose
  loss was fine, stays).

Everything stateful — progress, history, validation, checkpoints, when to give up — is in
:class:`~stso_jax.training.trainer.Trainer`.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from stso_jax import keys
from stso_jax.config import TrainConfig
from stso_jax.optim import RunningNormState, drop_subcell_progress, make_optimizer
from stso_jax.problem import Problem
from stso_jax.sharding import replicated, rollout_mesh
from stso_jax.training.devices import rollout_device_count
from stso_jax.update import apply_update, make_loss


class TrainState(NamedTuple):
    """What a checkpoint holds besides the history.

    Attributes:
        design: ``{"policy", "actuators"}`` pytree.
        opt_state: the optax state of :func:`~stso_jax.optim.make_optimizer`.
        iteration: int32 scalar, the number of iterations done (the next iteration's index).
        lr_scale: float32 scalar, the factor on every learning rate (1, halved each time the
            guard intervenes).
        skips: int32 scalar, how many times the guard intervened since an update was last
            kept (an iteration right after an undo keeps the count).
        fallback_design, fallback_opt_state: the state the last applied update started from
            (what an undone update returns to).
        cost_ema: float32 scalar, the running average of the mean training state cost over
            the accepted iterations (NaN before the first).
    """

    design: dict
    opt_state: Any
    iteration: jax.Array
    lr_scale: jax.Array
    skips: jax.Array
    fallback_design: dict
    fallback_opt_state: Any
    cost_ema: jax.Array


def make_train(
    problem: Problem, config: TrainConfig
) -> tuple[Callable[..., TrainState], Callable[[TrainState], tuple[TrainState, dict]]]:
    """``(init_fn, step_fn)`` for ``problem`` under ``config``.

    ``init_fn()`` draws the initial design from the init key (``init_fn(design)`` starts from
    a given design instead, with a fresh optimizer state); ``step_fn(state)`` runs iteration
    ``state.iteration`` with key ``train_key(seed, state.iteration)`` and returns the new state
    and the metrics of :func:`~stso_jax.update.make_update` (measured on the design *before*
    the step) plus ``skipped`` (the update was not applied), ``undone`` (the rollouts were not
    finite: design and optimizer state went back to ``state.fallback_*``), ``lr_scale``
    (after the step) and the actuator parameters of that design (``actuator_position``,
    ``actuator_width``, ...). Both place their outputs replicated on the rollout devices, so a
    fresh and a restored state run the same compiled program.
    """
    n_devices = rollout_device_count(config.rollouts, config.devices)
    mesh = rollout_mesh(n_devices)
    loss_fn = make_loss(
        problem,
        n_rollouts=config.rollouts,
        estimator=config.estimator,
        remat=config.remat,
        devices=list(mesh.devices.flat),
    )
    optimizer = make_optimizer(problem.grid, config.optimizer, actuation=problem.actuation)
    sharding = replicated(mesh)

    def schedule(iteration, kind):
        """The cosine factor of ``iteration`` if ``lr_schedule`` is ``kind``, else 1."""
        if config.lr_schedule != kind:
            return 1.0
        return 0.5 * (1.0 + jnp.cos(jnp.pi * iteration / config.iterations))

    def init_fn(design: dict | None = None) -> TrainState:
        if design is None:
            design = problem.init_design(keys.init_key(config.seed))
        # Strong dtypes (an actuator init may be weakly typed), so that the state going in
        # has the avals of the state coming out and step_fn compiles once.
        design = jax.tree.map(lambda x: jnp.asarray(x, x.dtype), design)
        opt_state = optimizer.init(design)
        state = TrainState(
            design,
            opt_state,
            jnp.zeros((), jnp.int32),
            jnp.ones((), jnp.float32),
            jnp.zeros((), jnp.int32),
            design,
            opt_state,
            jnp.full((), jnp.nan, jnp.float32),
        )
        return jax.device_put(state, sharding)

    def step_fn(state: TrainState) -> tuple[TrainState, dict]:
        key = keys.train_key(config.seed, state.iteration)
        scaled = make_optimizer(
            problem.grid,
            config.optimizer,
            actuation=problem.actuation,
            lr_scale=state.lr_scale * schedule(state.iteration, "cosine"),
            actuator_lr_scale=schedule(state.iteration, "cosine_actuators"),
        )
        design, opt_state, metrics = apply_update(
            loss_fn, scaled, state.design, state.opt_state, key
        )
        if config.optimizer.grad_clip is not None:
            metrics = {**metrics, "grad_clip_scale": _smallest_clip_scale(opt_state)}
        # float64 under x64: the guard's state stays float32, and a cost beyond float32's
        # range counts as not finite (it would make the running average inf)
        cost = metrics["state_cost_mean"].astype(jnp.float32)
        rollouts_ok = jnp.isfinite(metrics["loss"]) & jnp.isfinite(cost)
        if config.max_cost_jump is not None:
            jumped = cost > config.max_cost_jump * state.cost_ema  # False while the EMA is NaN
            rollouts_ok = rollouts_ok & ~jumped
        finite = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(design)]
        step_ok = jnp.isfinite(metrics["grad_norm"]) & jnp.all(jnp.stack(finite))
        ok = rollouts_ok & step_ok

        def pick(new, kept, undone):
            return jax.tree.map(
                lambda a, b, c: jnp.where(ok, a, jnp.where(rollouts_ok, b, c)), new, kept, undone
            )

        ema = jnp.where(jnp.isnan(state.cost_ema), cost, 0.9 * state.cost_ema + 0.1 * cost)
        recovered = jnp.minimum(1.0, state.lr_scale * config.lr_recovery)
        lr_scale = jnp.where(ok, recovered, 0.5 * state.lr_scale)
        metrics = {
            **metrics,
            "skipped": ~ok,
            "undone": ~rollouts_ok,
            "lr_scale": lr_scale,
            **{f"actuator_{name}": value for name, value in state.design["actuators"].items()},
        }
        undone_opt_state = drop_subcell_progress(state.fallback_opt_state, problem.grid)
        new_state = TrainState(
            pick(design, state.design, state.fallback_design),
            # the clip's norms are a record of the gradients measured, not of the design: a
            # skip or an undo keeps them (an undo would otherwise drop the last accepted
            # update's norm too, and keep the clip in its warm-up while training is unstable)
            _carry_running_norms(pick(opt_state, state.opt_state, undone_opt_state), opt_state),
            state.iteration + 1,
            lr_scale,
            # an accepted update of a design an undo restored (the previous iteration's) does
            # not end the count: otherwise undo, accept, undo, ... never stops a run whose
            # every update is undone
            jnp.where(ok, jnp.where(_restored(state), state.skips, 0), state.skips + 1),
            jax.tree.map(lambda a, b: jnp.where(ok, a, b), state.design, state.fallback_design),
            jax.tree.map(
                lambda a, b: jnp.where(ok, a, b), state.opt_state, state.fallback_opt_state
            ),
            jnp.where(ok, ema, state.cost_ema),
        )
        return new_state, metrics

    return init_fn, jax.jit(step_fn, in_shardings=sharding, out_shardings=sharding)


def _is_clip(node) -> bool:
    return isinstance(node, RunningNormState)


def _smallest_clip_scale(opt_state) -> jax.Array:
    """The smallest factor :func:`~stso_jax.optim.clip_to_running_norm` scaled a parameter
    group's gradient by in this update (1: no group was clipped, or none is trained)."""
    scales = [n.scale for n in jax.tree.leaves(opt_state, is_leaf=_is_clip) if _is_clip(n)]
    return jnp.min(jnp.stack(scales)) if scales else jnp.ones((), jnp.float32)


def _carry_running_norms(opt_state, proposed):
    """``opt_state`` with the state of every gradient clip taken from ``proposed``."""
    return jax.tree.map(
        lambda node, new: new if _is_clip(node) else node, opt_state, proposed, is_leaf=_is_clip
    )


def _restored(state: TrainState) -> jax.Array:
    """Whether the last iteration undid its update (bool scalar): accepting one from the
    design it restored proves nothing yet. Read off the optimiser's step counters (Adam's
    ``count``): an applied update leaves them one above the fallback's, a skipped one too
    (its state is the last applied one's), an undo sets them back to the fallback's. The
    design alone cannot tell: an accepted update can leave it as it was (a learning rate of
    0, positions that stay on their nodes)."""

    def steps(opt_state):  # the integer leaves but the clip's, which an undo keeps
        leaves = jax.tree.leaves(opt_state, is_leaf=_is_clip)
        return [x for x in leaves if not _is_clip(x) and jnp.issubdtype(x.dtype, jnp.integer)]

    counters = [
        jnp.all(a == b) for a, b in zip(steps(state.opt_state), steps(state.fallback_opt_state))
    ]
    return jnp.all(jnp.stack(counters)) if counters else jnp.asarray(False)
