"""Optimisers for the design pytree: optax, partitioned by parameter group, with grid snap.

``make_optimizer`` builds ``optax.partition`` over three groups — policy weights, actuator
positions, actuator widths — each with its own Adam learning rate. Positions then pass through
:func:`grid_snap`, widths through :func:`keep_at_least`. With ``grad_clip`` set, each trained
group's gradient (learning rate > 0) first passes :func:`clip_to_running_norm`.

Grid snap (paper §6.3, docs/concepts.md §7). The system only sees positions on grid nodes. With
``mode="virtual"`` the transform keeps a continuous virtual position ``v`` in its state:
``v <- clip(v + update)``, applied position ``x_p = snap(v)``, and it returns
``x_p_new - x_p_old``, so ``optax.apply_updates`` keeps the design on the grid while ``v``
accumulates sub-cell progress. ``mode="round"`` is the older rule the paper improves on,
``x_p <- snap(clip(x_p + update))`` (an update below half a cell never moves it);
``mode="none"`` only clips to the node range. On a periodic axis "clip" wraps into ``[0, L)``
instead (:meth:`~stso_jax.grid.Grid.clip`), so an actuator can travel round the domain.
"""

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from stso_jax import _checks
from stso_jax.actuation.footprints import DEFAULT_PARAMETERS
from stso_jax.config import SNAP_MODES, OptimizerConfig, did_you_mean
from stso_jax.grid import Grid


class GridSnapState(NamedTuple):
    """State of :func:`grid_snap` with ``mode="virtual"``: ``v``, same tree as the positions."""

    virtual: Any  # a pytree shaped like the positions


def grid_snap(grid: Grid, mode: str = "virtual") -> optax.GradientTransformation:
    """Keep positions ``(..., ndim)`` on the nodes of ``grid`` (see the module docstring).

    Must be the last transform of the position chain: it turns a step into the difference of
    two snapped positions. Needs ``params`` in ``update``.
    """
    _checks.one_of("snap", mode, SNAP_MODES)

    clip = grid.clip  # to the node range; round a periodic axis

    def init_fn(params):
        if mode == "virtual":
            return GridSnapState(virtual=jax.tree.map(jnp.asarray, params))
        return optax.EmptyState()

    def update_fn(updates, state, params=None):
        if params is None:
            raise ValueError("grid_snap needs the current params in update()")
        if mode == "virtual":
            virtual = jax.tree.map(lambda v, u: clip(v + u), state.virtual, updates)
            target = jax.tree.map(grid.snap, virtual)
            state = GridSnapState(virtual=virtual)
        elif mode == "round":
            target = jax.tree.map(lambda p, u: grid.snap(clip(p + u)), params, updates)
        else:
            target = jax.tree.map(lambda p, u: clip(p + u), params, updates)
        return jax.tree.map(lambda new, old: new - old, target, params), state

    return optax.GradientTransformation(init_fn, update_fn)


#: gradients whose norms grad_clip's median is taken over (OptimizerConfig.grad_clip)
CLIP_WINDOW = 16


class RunningNormState(NamedTuple):
    """State of :func:`clip_to_running_norm`: the latest finite gradient norms (``+inf`` in the
    slots not yet filled), how many finite norms were recorded, and the latest scale."""

    norms: jax.Array  # (window,) float32
    count: jax.Array  # () int32
    scale: jax.Array  # () float32: the factor the latest gradient was scaled by (1: not clipped)


def clip_to_running_norm(factor: float, window: int = CLIP_WINDOW) -> optax.GradientTransformation:
    """Scale a gradient whose global norm exceeds ``factor`` times the median norm of the last
    ``window`` gradients down to that bound (its direction kept).

    A guard against heavy-tailed gradient estimates: a gradient thousands of times the usual
    (from a rollout whose closed loop is briefly unstable, for instance) would otherwise fill
    Adam's moment estimates, and move every parameter in its direction for
    tens of steps. The median ignores such outliers, and follows a sustained change of scale
    within ``window / 2`` steps. The first ``window // 2`` finite gradients pass unclipped, so
    a run's first large gradients reach Adam as they are (its first step is sign-like whatever
    their size); from then on the median is that of the finite norms recorded so far, up to the last
    ``window``. A gradient whose norm is not finite, or while the median is 0 (a group whose
    gradient has been exactly zero), passes unchanged; a non-finite norm is not recorded (the
    training guard skips such an update). The norm is computed in the gradient's dtype and
    recorded in float32 (capped at float32's largest value).
    """
    if not (_checks.is_real(factor) and 1.0 <= factor < float("inf")):
        raise ValueError(f"factor must be a finite number in [1, inf), got {factor!r}")
    _checks.positive_int("window", window, minimum=2)
    largest = float(jnp.finfo(jnp.float32).max)
    warm_up = window // 2

    def update_fn(updates, state, params=None):
        del params
        norm = optax.tree.norm(updates)
        bound = (factor * recorded_median(state)).astype(norm.dtype)
        active = state.count >= warm_up
        finite = jnp.isfinite(norm)
        clip = active & finite & (bound > 0) & (norm > bound)
        scale = jnp.where(clip, bound / norm, 1.0)
        slot = state.count % window
        recorded = jnp.minimum(norm, largest).astype(jnp.float32)
        norms = jnp.where(finite, state.norms.at[slot].set(recorded), state.norms)
        state = RunningNormState(
            norms, state.count + finite.astype(jnp.int32), scale.astype(jnp.float32)
        )
        return jax.tree.map(lambda u: u * scale.astype(u.dtype), updates), state

    return optax.GradientTransformation(_empty_running_norms(window), update_fn)


def _unclipped_running_norm(window: int = CLIP_WINDOW) -> optax.GradientTransformation:
    """The state of :func:`clip_to_running_norm` for a group that is not trained: updates pass
    unchanged, no norm is recorded and the scale stays 1 (a checkpoint of the design
    optimizer has the same layout whether a group's rate is 0 or not)."""

    def update_fn(updates, state, params=None):
        del params
        return updates, state._replace(scale=jnp.ones_like(state.scale))

    return optax.GradientTransformation(_empty_running_norms(window), update_fn)


def _empty_running_norms(window: int):
    """The ``init`` of both: no norm recorded yet (``+inf`` slots), scale 1."""

    def init_fn(params):
        del params
        return RunningNormState(
            jnp.full((window,), jnp.inf, jnp.float32),
            jnp.zeros((), jnp.int32),
            jnp.ones((), jnp.float32),
        )

    return init_fn


def recorded_median(state: RunningNormState) -> jax.Array:
    """The median of the finite norms ``state`` holds (the ``min(count, window)`` filled
    slots; the others are ``+inf``, so they sort last); ``+inf`` before any was recorded."""
    window = state.norms.shape[0]
    filled = jnp.minimum(state.count, window)
    ordered = jnp.sort(state.norms)
    low = ordered[jnp.maximum(filled - 1, 0) // 2]
    high = ordered[filled // 2]
    return jnp.where(filled > 0, 0.5 * (low + high), jnp.inf)


def drop_subcell_progress(opt_state, grid: Grid):
    """``opt_state`` with the virtual positions of every :func:`grid_snap` state moved onto
    their snapped nodes (the sub-cell progress dropped).

    The training guard applies this when it undoes an update: a virtual position just short of
    a cell boundary would otherwise cross it again with the next step however small the guard
    makes it, and the actuator jump the guard rejected would be retried at every iteration.
    """

    def reset(node):
        if isinstance(node, GridSnapState):
            return GridSnapState(virtual=jax.tree.map(grid.snap, node.virtual))
        return node

    return jax.tree.map(reset, opt_state, is_leaf=lambda node: isinstance(node, GridSnapState))


def keep_at_least(minimum: float) -> optax.GradientTransformation:
    """Project ``params + update`` onto ``[minimum, inf)`` (keeps widths positive)."""
    _checks.positive("minimum", minimum)

    def update_fn(updates, state, params=None):
        if params is None:
            raise ValueError("keep_at_least needs the current params in update()")
        return jax.tree.map(lambda u, p: jnp.maximum(p + u, minimum) - p, updates, params), state

    return optax.GradientTransformation(lambda params: optax.EmptyState(), update_fn)


def design_labels(design) -> dict:
    """Group label per leaf: ``"policy"``, or the actuator parameter's name (``"position"``,
    ``"width"``, ...). ``ValueError`` for a design with more than policy and actuators."""
    others = sorted(set(design) - {"policy", "actuators"})
    if others:
        raise ValueError(
            f"the design optimiser takes a design of policy and actuators; this one also has "
            f"{', '.join(map(repr, others))}: physical coefficients (design['physics']) are "
            "not optimised by it; step them with an optax transform of your own, or leave them "
            "out of the design"
        )
    return {
        "policy": jax.tree.map(lambda _: "policy", design["policy"]),
        "actuators": {name: name for name in design["actuators"]},
    }


def make_optimizer(
    grid: Grid,
    config: OptimizerConfig | None = None,
    *,
    actuation=None,
    lr_scale=1.0,
    actuator_lr_scale=1.0,
):
    """The design optimiser: Adam for the policy and for each actuator parameter, the grid snap
    on positions, a floor on widths (what each parameter's
    :class:`~stso_jax.actuation.ActuatorParameter` asks); with ``config.grad_clip``, each
    trained group's gradient is clipped to its running median norm first
    (:func:`clip_to_running_norm`).

    Args:
        grid: the grid actuator positions snap to.
        config: learning rates and snap rule (default: :class:`OptimizerConfig`'s defaults).
        actuation: the problem's actuation, whose :meth:`parameters` name the actuator
            parameters (default: position and width).
        lr_scale: a factor on every learning rate (a float or a traced scalar: the training
            loop halves it after an update it had to skip); the optimiser's state does not
            depend on it.
        actuator_lr_scale: a further factor on the actuator parameters' learning rates (the
            ``cosine_actuators`` schedule).
    """
    config = OptimizerConfig() if config is None else config
    parameters = DEFAULT_PARAMETERS if actuation is None else actuation.parameters()

    def adam(lr, scale=lr_scale):
        if lr == 0:
            return optax.set_to_zero()
        return optax.adam(lr * scale, b1=config.b1, b2=config.b2)

    min_width = config.min_width if config.min_width is not None else 0.5 * min(grid.spacing)
    constraints = {
        "grid": lambda: grid_snap(grid, config.snap),
        "min_width": lambda: keep_at_least(min_width),
    }
    _check_learning_rates(config, parameters)

    def clip(lr):
        if config.grad_clip is None:
            return []
        # a frozen group (learning rate 0) is neither clipped nor counted as clipped, but
        # keeps the clip's state: the optimizer state has one layout whatever the rates
        return [_unclipped_running_norm() if lr == 0 else clip_to_running_norm(config.grad_clip)]

    transforms = {"policy": optax.chain(*clip(config.policy_lr), adam(config.policy_lr))}
    for name, spec in parameters.items():
        if isinstance(spec.learning_rate, str):
            lr = getattr(config, spec.learning_rate)
        else:
            lr = config.learning_rates.get(name, spec.learning_rate)
        steps = [*clip(lr), adam(lr, lr_scale * actuator_lr_scale)]
        steps += [constraints[spec.constraint]()] if spec.constraint else []
        transforms[name] = optax.chain(*steps)
    return optax.partition(transforms, design_labels)


def _check_learning_rates(config: OptimizerConfig, parameters: dict) -> None:
    """``ValueError`` naming an entry of ``learning_rates`` that no actuator parameter takes
    (a misspelt name would otherwise leave its parameter at the default rate)."""
    fields = {f.name for f in dataclasses.fields(OptimizerConfig)}
    for name, spec in parameters.items():
        rate = spec.learning_rate
        if isinstance(rate, str) and (rate not in fields or not rate.endswith("_lr")):
            raise ValueError(
                f"actuator parameter {name!r} takes its learning rate from "
                f"{rate!r}, which is no learning-rate field of OptimizerConfig (those ending in "
                "_lr are); name one, or give it a default rate (a float)"
            )
    takes = [n for n, spec in parameters.items() if not isinstance(spec.learning_rate, str)]
    own = {n: spec.learning_rate for n, spec in parameters.items() if n not in takes}
    for name in config.learning_rates:
        if name in takes:
            continue
        if name in own:
            raise ValueError(
                f"learning_rates names {name!r}, whose rate is {own[name]} (set that field instead)"
            )
        near = did_you_mean(name, takes)
        listed = ", ".join(takes) if takes else "none (position and width have fields of their own)"
        raise ValueError(
            f"learning_rates names {name!r}{near}, which is no parameter of this actuation that "
            f"takes its rate from learning_rates; those are: {listed}"
        )
