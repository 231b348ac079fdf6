"""One STSO iteration as one jitted pure function ``(design, opt_state, key) -> ...``.

rollouts -> estimator objective -> ``jax.value_and_grad`` -> optax update, all inside one
``jax.jit``; the caller (the Trainer) only feeds keys and records metrics.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax

from stso_jax import _checks
from stso_jax.config import DEFAULT_ESTIMATOR
from stso_jax.loss import AbstractEstimator, get_estimator, objective
from stso_jax.problem import Design, Problem
from stso_jax.rollouts import RolloutOptions, batch_rollout
from stso_jax.sharding import check_divisible, replicated, rollout_mesh

Metrics = dict


def make_loss(
    problem: Problem,
    *,
    n_rollouts: int,
    estimator: str | AbstractEstimator = DEFAULT_ESTIMATOR,
    remat: bool = True,
    unroll: int = 1,
    devices=None,
) -> Callable[[Design, jax.Array], tuple[jax.Array, dict]]:
    """``(design, key) -> (objective, stats)`` for ``estimator`` over ``n_rollouts`` rollouts.

    ``objective`` is the scalar whose ``jax.grad`` is the estimator's gradient. For ``direct``
    it is ``mean(J + P/2)``; for the weighted estimators its value is the paper's loss, but
    ``pathwise`` and ``likelihood_ratio`` hold parts of it constant, so finite differences of
    the value give ``naive``'s gradient, not theirs (``docs/concepts.md`` §6). A design with
    ``"physics"`` coefficients takes the ``direct`` estimator only (``ValueError`` otherwise).

    ``devices``: as :func:`~stso_jax.sharding.rollout_mesh` (None: all devices); the rollouts
    are split over them and the weights normalised over all rollouts.
    """
    _checks.positive_int("n_rollouts", n_rollouts)
    estimator = get_estimator(estimator)
    _checks.positive_int("unroll", unroll)
    mesh = rollout_mesh(devices)
    check_divisible(n_rollouts, mesh)

    options = RolloutOptions(
        score_function=estimator.score_function,
        noise_term_gradient=estimator.noise_term_gradient,
        remat=remat,
        unroll=unroll,
    )

    def loss_fn(design, key):
        if "physics" in design and estimator.name != "direct":
            # their weights' normaliser depends on the physics, and the likelihood-ratio
            # surrogate does not see it: no consistent gradient in the coefficients
            raise ValueError(
                f"a design with physical coefficients (design['physics']) is differentiated by "
                f"the direct estimator only, got estimator {estimator.name!r}"
            )
        trajectories = batch_rollout(
            problem,
            design,
            key,
            n_rollouts,
            mesh=mesh,
            options=options,
        )
        return objective(trajectories, problem.rho, estimator)

    return loss_fn


def make_update(
    problem: Problem,
    optimizer: optax.GradientTransformation,
    *,
    n_rollouts: int,
    estimator: str | AbstractEstimator = DEFAULT_ESTIMATOR,
    remat: bool = True,
    unroll: int = 1,
    devices=None,
    jit: bool = True,
) -> Callable[[Design, Any, jax.Array], tuple[Design, Any, Metrics]]:
    """The STSO update ``(design, opt_state, key) -> (design, opt_state, metrics)``.

    Options as :func:`make_loss`. ``remat`` (default on) recomputes each step in the backward
    pass: memory stays O(steps x state) and, measured on heat1d on a CPU, it is also faster
    than storing every residual (see ``benchmarks/``).

    With ``jit`` (default) the update is jitted with the design, optimizer state, key and
    metrics replicated over the devices; ``jit=False`` returns the plain function for the
    caller to transform.

    ``metrics`` (scalars): ``loss`` (the estimator's objective), ``stso_loss`` (the paper's loss
    value), ``state_cost_mean``, ``state_cost_std``, ``control_effort`` (mean P), ``ess``,
    ``max_weight``, ``grad_norm``; all computed on the design *before* the step.
    """
    mesh = rollout_mesh(devices)
    loss_fn = make_loss(
        problem,
        n_rollouts=n_rollouts,
        estimator=estimator,
        remat=remat,
        unroll=unroll,
        devices=list(mesh.devices.flat),
    )

    def update(design, opt_state, key):
        return apply_update(loss_fn, optimizer, design, opt_state, key)

    if not jit:
        return update
    # Replicated in and out: inputs equal on every process become global arrays when the mesh
    # spans processes, and every process can read the returned design and metrics.
    sharding = replicated(mesh)
    return _Placed(jax.jit(update, in_shardings=sharding, out_shardings=sharding), sharding)


class _Placed:
    """A jitted update whose arguments are first placed as its outputs are (replicated on the
    mesh): a design fresh from ``init_design`` lies on one device, and the outputs of the first
    call would otherwise make the second call compile the program again. Every other attribute
    (``lower``, ``trace``, ``eval_shape``, ...) is the jitted function's, unplaced (``lower``
    takes abstract shapes). In several processes the arguments go as given (the jit makes
    process-local values global), and a second call compiles again there."""

    def __init__(self, jitted, sharding):
        self.jitted, self.sharding = jitted, sharding
        functools.update_wrapper(self, jitted)

    def __call__(self, design, opt_state, key):
        args = (design, opt_state, key)
        if jax.process_count() == 1:
            args = jax.device_put(args, self.sharding)
        return self.jitted(*args)

    def __getattr__(self, name):
        return getattr(self.jitted, name)


def apply_update(loss_fn, optimizer, design, opt_state, key):
    """One optimiser step on ``loss_fn(design, key) -> (objective, stats)``:
    ``(design, opt_state, metrics)`` with the metrics of :func:`make_update`."""
    (value, stats), grads = jax.value_and_grad(loss_fn, has_aux=True)(design, key)
    updates, opt_state = optimizer.update(grads, opt_state, design)
    design = optax.apply_updates(design, updates)
    grad_norm = jnp.sqrt(sum(jnp.sum(g**2) for g in jax.tree.leaves(grads)))
    metrics = {"loss": value, **stats, "grad_norm": grad_norm}
    return design, opt_state, metrics
