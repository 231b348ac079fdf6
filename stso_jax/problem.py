"""A control problem: the static things one STSO run needs, and the design pytree it optimises.

The design is one pytree, so one ``jax.grad`` and one optax update serve policy and actuators::

    {"policy": <flax params>, "actuators": {"position": (N, ndim), "width": (N,)}}
"""

from __future__ import annotations

import inspect
import math
import typing

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from stso_jax import _checks
from stso_jax.actuation import AbstractActuation, FootprintActuation
from stso_jax.cost import AbstractCost, TrackingCost
from stso_jax.grid import Grid
from stso_jax.spde.base import AbstractSPDE

Design = typing.NewType("Design", dict)
Design.__doc__ = """The design pytree that training optimises: a plain dict (a JAX pytree),

    {"policy": <flax params of Problem.policy>,
     "actuators": {"position": (N, ndim) array, "width": (N,) array, ...},
     "physics": {"diffusivity": scalar, ...}}     # optional, AbstractSPDE.bind

with positions in the grid's length units. ``"physics"`` is for studies of the coefficients
(``jax.vmap`` or ``jax.grad`` of a rollout or of the ``direct`` estimator's loss over them):
the design optimiser and training take policy and actuators only. :meth:`Problem.init_design`
makes a fresh one,
:meth:`Problem.check_design` checks one; ``Design(d)`` is ``d`` itself."""


class Problem:
    """SPDE, actuation model, policy network, state cost, horizon and temperature ``rho``.

    Args:
        spde: the controlled SPDE (its ``dt`` is the control and cost interval).
        actuation: the actuator model; its force must have the SPDE's noise shape.
        policy: a flax module ``(x, t / T) -> (N,)``.
        cost: the state cost.
        horizon: final time ``T`` (> 0), a whole number of steps ``dt``.
        rho: inverse temperature (> 0); the noise enters as ``rho^{-1/2} dW``.
        name: a label for logs and plots.
    """

    def __init__(
        self,
        spde: AbstractSPDE,
        actuation: AbstractActuation,
        policy: nn.Module,
        cost: AbstractCost,
        *,
        horizon: float,
        rho: float,
        name: str = "problem",
    ):
        for label, value, kind in (
            ("spde", spde, AbstractSPDE),
            ("actuation", actuation, AbstractActuation),
            ("policy", policy, nn.Module),
            ("cost", cost, AbstractCost),
        ):
            if not isinstance(value, kind):
                raise ValueError(f"{label} must be a {kind.__name__}, got {type(value).__name__}")
        if actuation.force_shape != spde.noise_shape:
            raise ValueError(
                f"actuation force shape {actuation.force_shape} must equal the SPDE's noise "
                f"shape {spde.noise_shape} (channels where control and noise enter x grid)"
            )
        _check_cost_channels(cost, spde.state_shape)
        _check_same_grid(spde.grid, actuation, cost)
        _check_step(spde)
        self.horizon = float(_checks.positive("horizon", horizon))
        self.rho = float(_checks.positive("rho", rho))
        self.n_steps = _checks.whole_steps(self.horizon, spde.dt)
        self.spde, self.actuation, self.policy, self.cost = spde, actuation, policy, cost
        self.name = name
        check_grid = getattr(policy, "check_grid", None)  # a policy that is the grid's own
        if check_grid is not None:
            check_grid(spde.grid)
        _check_call(policy)
        out = jax.eval_shape(
            lambda k: policy.apply(
                policy.init(k, jnp.zeros(spde.state_shape), 0.0), jnp.zeros(spde.state_shape), 0.0
            ),
            jax.random.key(0),
        )
        _checks.shape("policy output", out.shape, (actuation.n_actuators,))
        declared = set(actuation.parameters())
        returned = set(jax.eval_shape(actuation.init_params, jax.random.key(0)))
        if declared != returned:
            kind = type(actuation).__name__
            raise ValueError(
                f"{kind}.init_params returns {sorted(returned)} but {kind}.parameters() "
                f"declares {sorted(declared)}: a learnable parameter is declared in "
                "parameters() (how it is learned) and returned by init_params (its start), both"
            )

    @property
    def dt(self) -> float:
        return self.spde.dt

    @property
    def grid(self):
        return self.spde.grid

    def init_design(self, key: jax.Array, *, snap: bool = True) -> Design:
        """Fresh design: policy weights from ``policy.init``, actuators from their init box.

        ``snap`` puts the initial positions on grid nodes (what the grid-snap optimizer keeps).
        """
        key_policy, key_actuators = jax.random.split(key)
        x0 = jnp.zeros(self.spde.state_shape)
        actuators = self.actuation.init_params(key_actuators)
        if snap:
            actuators = {**actuators, "position": self.actuation.grid.snap(actuators["position"])}
        return {"policy": self.policy.init(key_policy, x0, 0.0), "actuators": actuators}

    def check_design(self, design: Design) -> None:
        """Host-side check of a concrete design (shapes, positions in range, widths > 0)."""
        if not isinstance(design, dict) or not (
            {"policy", "actuators"} <= set(design) <= {"policy", "actuators", "physics"}
        ):
            raise ValueError(
                "design must be a dict with keys 'policy' and 'actuators' (and 'physics')"
            )
        self.actuation.check_params(design["actuators"])
        unknown = set(design.get("physics", {})) - set(self.spde.coefficients())
        if unknown:
            raise ValueError(
                f"design['physics'] names no coefficient of {type(self.spde).__name__}: "
                f"{', '.join(sorted(unknown))} (it has: "
                f"{', '.join(self.spde.coefficients()) or 'none'})"
            )
        expected = jax.eval_shape(
            self.policy.init, jax.random.key(0), jnp.zeros(self.spde.state_shape), 0.0
        )
        got = _shapes(design["policy"])
        want = _shapes(expected)
        if got != want:
            differ = [
                f"{path} is {got.get(path, 'missing')} in the design, "
                f"{want.get(path, 'absent')} in the policy"
                for path in sorted(got.keys() | want.keys())
                if got.get(path) != want.get(path)
            ]
            more = f" and {len(differ) - 2} more" if len(differ) > 2 else ""
            raise ValueError(
                "design['policy'] does not match the policy network's parameters (a design "
                f"of another problem or policy?): {'; '.join(differ[:2])}{more}"
            )

    def controls(self, policy_params, x: jax.Array, t: jax.Array, method=None) -> jax.Array:
        """``u = gain * policy(x, t / T)``, shape ``(N,)``; ``method``: the policy's method to
        apply in place of ``__call__`` (e.g. a :class:`~stso_jax.ModalMLP`'s ``"head"`` on
        coefficients the rollout read off its modal state)."""
        out = self.policy.apply(policy_params, x, t / self.horizon, method=method)
        return self.actuation.gain * out


def _shapes(params) -> dict[str, tuple[int, ...]]:
    """``{"Dense_0/kernel": shape, ...}`` of a parameter tree."""
    leaves = jax.tree_util.tree_flatten_with_path(params)[0]
    return {
        "/".join(str(getattr(k, "key", getattr(k, "idx", k))) for k in path): tuple(jnp.shape(leaf))
        for path, leaf in leaves
    }


def _check_step(spde: AbstractSPDE) -> None:
    """``ValueError`` unless ``spde.step`` maps a state and an impulse to one state (traced,
    not run: an SPDE of one's own that overrides ``step`` is caught here, not inside the
    rollouts' ``scan``)."""
    x0 = jax.eval_shape(spde.initial_state, jax.random.key(0))  # the rollouts' carry
    state = jax.ShapeDtypeStruct(spde.state_shape, x0.dtype)
    impulse = jax.ShapeDtypeStruct(spde.noise_shape, x0.dtype)
    out = jax.eval_shape(spde.step, state, jnp.zeros((), x0.dtype), impulse)
    name = f"{type(spde).__name__}.step(x, t, impulse)"
    if not isinstance(out, jax.ShapeDtypeStruct):
        raise ValueError(f"{name} must return one array of the state's shape, got {out!r}")
    _checks.shape(name, out.shape, spde.state_shape)
    if out.dtype != x0.dtype:
        raise ValueError(
            f"{name} must return the state's dtype {x0.dtype} (that of initial_state), got "
            f"{out.dtype}"
        )


def _check_same_grid(grid, actuation, cost) -> None:
    """Footprints and a tracking cost on another grid of the same shape (another side length
    or boundary) would place actuators and regions in the wrong coordinates and integrate with
    the wrong ``dV``; only their shapes are checked elsewhere."""
    parts = []
    if isinstance(actuation, FootprintActuation):
        parts.append(("actuation", actuation.grid))
    if isinstance(getattr(cost, "grid", None), Grid):
        parts.append(("cost", cost.grid))
    for label, other in parts:
        if not grid.matches(other):
            raise ValueError(
                f"{label} is on {other}, the SPDE on {grid}: build both on the SPDE's grid "
                "(spde.grid)"
            )


def _check_cost_channels(cost: AbstractCost, state_shape: tuple[int, ...]) -> None:
    """``ValueError`` if a :class:`TrackingCost` of a state with several channels has weights
    of one channel (what ``region_tracking_cost`` makes by default), which broadcast would
    track every channel alike (e.g. a beam's velocity to the displacement's target). Weights
    without a channel axis (a scalar, a field) weight every channel on purpose and pass."""
    if not isinstance(cost, TrackingCost):
        return
    arrays = (
        ("target", getattr(cost, "target", None)),
        ("weight", getattr(cost, "weight", None)),
        ("terminal_weight", getattr(cost, "terminal_weight", None)),
    )
    # TrackingCost's own sum (a subclass may read its arrays otherwise, e.g. a target per
    # step): an array that broadcasts to more values than the state has (a (16, 1) weight on
    # states (1, 16) sums a 16 x 16 square) is a wrong cost, not an error
    for label, values in arrays if type(cost) is TrackingCost else ():
        if values is not None and _broadcast(np.shape(values), state_shape) is None:
            raise ValueError(
                f"cost {label} has shape {values.shape}, which does not broadcast to the "
                f"state's shape {tuple(state_shape)} (channels, *grid.shape): give it that shape "
                "or one that broadcasts to it (a scalar, the grid's shape)"
            )
    channels = state_shape[0]
    if channels == 1:
        return
    for label, weight in arrays[1:]:
        if weight is None:
            continue
        shape = np.shape(weight)
        if len(shape) == len(state_shape) and shape[0] == 1:
            raise ValueError(
                f"cost {label} has shape {shape}: one channel's weights, which would track all "
                f"{channels} channels of the state {tuple(state_shape)} alike; give it "
                f"{channels} channels (region_tracking_cost(..., n_channels={channels}, "
                "channel=the one to track))"
            )


def _broadcast(shape: tuple[int, ...], to: tuple[int, ...]) -> tuple[int, ...] | None:
    """The shape ``shape`` and ``to`` broadcast to if it holds as many values as ``to`` (a
    leading axis of 1 more is harmless); None if they do not broadcast or give more."""
    try:
        both = np.broadcast_shapes(shape, tuple(to))
    except ValueError:
        return None
    return both if math.prod(both) == math.prod(to) else None


def _check_call(policy: nn.Module) -> None:
    """``ValueError`` naming the policy unless its ``__call__`` takes ``(x, t)``, as every
    rollout calls it (Flax's own TypeError does not say what the library passes)."""
    try:
        signature = inspect.signature(type(policy).__call__)
    except (TypeError, ValueError):  # no signature to read: the call itself will tell
        return
    try:
        signature.bind(policy, None, None)
    except TypeError:
        raise ValueError(
            f"{type(policy).__name__}.__call__ must take (x, t): x the state, shape (C, *grid), "
            f"and t the time as a fraction of the horizon; it is __call__{signature}"
        ) from None
