"""State costs, written as quadratures so their value does not change meaning with resolution.

A cost has a running rate ``running(t, X)`` (already integrated over space) and a terminal
term; the rollout accumulates ``J = sum_{n=1}^{K} running(t_n, X_n) dt + terminal(X_K)``.
"""

from __future__ import annotations

import abc
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax import _checks
from stso_jax.grid import Grid


class AbstractCost(abc.ABC):
    """A state cost functional; both methods are pure functions of one state."""

    @abc.abstractmethod
    def running(self, t: jax.Array, x: jax.Array) -> jax.Array:
        """Cost rate at time ``t`` (scalar, per unit time)."""

    def terminal(self, x: jax.Array) -> jax.Array:
        """Cost of the final state (scalar). Default 0."""
        return jnp.zeros((), x.dtype)


class TrackingCost(AbstractCost):
    """``running = sum_j sum_c w_c(j) (X_c(j) - X*_c(j))^2 dV`` (paper eq. supeq:cost).

    With ``w = kappa 1_S`` on one channel this is ``kappa sum_j (h(j) - h_des(j))^2 1_S(j) dV``.

    Args:
        grid: the SPDE's grid (for ``dV``).
        target: ``X*``, broadcastable to the state shape ``(C, *grid.shape)``.
        weight: ``w >= 0``, broadcastable to the state shape (kappa times an indicator, ...).
        terminal_weight: optional ``w_T >= 0`` for a terminal term of the same form.
    """

    def __init__(self, grid: Grid, target, weight, terminal_weight=None):
        self.grid = grid
        self.target = np.asarray(target, dtype=np.float64)
        self.weight = np.asarray(weight, dtype=np.float64)
        if np.any(self.weight < 0):
            raise ValueError("cost weight must be >= 0 everywhere")
        self.terminal_weight = (
            None if terminal_weight is None else np.asarray(terminal_weight, dtype=np.float64)
        )
        if self.terminal_weight is not None and np.any(self.terminal_weight < 0):
            raise ValueError("cost terminal_weight must be >= 0 everywhere")

    def _quadrature(self, weight, x):
        error = x - jnp.asarray(self.target, x.dtype)
        return jnp.sum(jnp.asarray(weight, x.dtype) * error**2) * self.grid.dV

    def running(self, t, x):
        return self._quadrature(self.weight, x)

    def terminal(self, x):
        if self.terminal_weight is None:
            return jnp.zeros((), x.dtype)
        return self._quadrature(self.terminal_weight, x)


class CostSupport(NamedTuple):
    """Where a :class:`TrackingCost` sees the state, as :func:`cost_support` finds it.

    ``rows``: one index array per field axis (the nodes along it at which some weight is
    nonzero), or None for an axis that needs every node. ``points``: flat indices into the
    block ``x[(..., *np.ix_(*rows))]`` of shape ``(C, *rows' lengths)`` of its entries with a
    nonzero weight, or None for all of them. ``cost``: the same cost as a function of those
    entries, ``block.reshape(-1)[points]`` (the block itself where ``points`` is None).
    """

    rows: tuple
    points: np.ndarray | None
    cost: TrackingCost


def cost_support(cost: AbstractCost, state_shape: tuple[int, ...]) -> CostSupport | None:
    """The nodes a :class:`TrackingCost` of states ``(C, *field)`` of ``state_shape`` can see
    (where its running or terminal weight is nonzero), and the cost on them: its value is the
    same, since every other term is zero. None if the cost is not a :class:`TrackingCost`
    (a subclass may see the state elsewhere) or needs the whole field."""
    if type(cost) is not TrackingCost:
        return None
    seen = np.broadcast_to(cost.weight, state_shape) > 0
    if cost.terminal_weight is not None:
        seen = seen | (np.broadcast_to(cost.terminal_weight, state_shape) > 0)
    rows = []
    for axis in range(1, len(state_shape)):
        others = tuple(a for a in range(len(state_shape)) if a != axis)
        index = np.flatnonzero(seen.any(axis=others))
        rows.append(None if len(index) == state_shape[axis] else index)
    block_index = (
        slice(None),
        *np.ix_(*(np.arange(n) if r is None else r for n, r in zip(state_shape[1:], rows))),
    )
    points = np.flatnonzero(seen[block_index])
    if points.size == seen[block_index].size:
        points = None
    if points is None and all(r is None for r in rows):
        return None

    def restrict(values):
        if values is None:
            return None
        block = np.broadcast_to(values, state_shape)[block_index]
        return block if points is None else block.reshape(-1)[points]

    restricted = TrackingCost(
        cost.grid,
        restrict(cost.target),
        restrict(cost.weight),
        terminal_weight=restrict(cost.terminal_weight),
    )
    return CostSupport(tuple(rows), points, restricted)


def region_mask(grid: Grid, region) -> np.ndarray:
    """Indicator of a box on ``grid``: ``region`` is one ``(low, high)`` pair per axis.

    Bounds are in length units and inclusive; returns a float64 array of shape ``grid.shape``.
    On a periodic axis of length ``L`` a box wraps round the ring, as footprints do: a node is
    inside if one of its images ``x + k L`` is, so ``(1.8, 2.2)`` on a ring of length 2 holds
    the nodes from 1.8 to 0.2, and ``(0.8, 1.0)`` on a ring of length 1 the node at 0.
    """
    region = tuple(region)
    if grid.ndim == 1 and len(region) == 2 and np.ndim(region[0]) == 0:
        region = (region,)
    pairs = all(np.ndim(pair) == 1 and len(pair) == 2 for pair in region)
    if len(region) != grid.ndim or not pairs:
        example = ", ".join(f"({a}0, {a}1)" for a in "xyz"[: grid.ndim])
        raise ValueError(
            f"region must have one (low, high) pair per axis, ({example}) on this "
            f"{grid.ndim}D grid, got {region!r}"
        )
    inside = np.ones(grid.shape, dtype=bool)
    for axis, (low, high) in enumerate(region):
        if low > high:
            raise ValueError(f"region bounds must satisfy low <= high, got {(low, high)}")
        coords = grid.points[..., axis]
        length = grid.lengths[axis]
        tol = 1e-9 * length
        if grid.periodic[axis]:
            # distance from low up to the node's next image at or above it
            ahead = np.mod(coords - low + tol, length) - tol
            inside &= ahead <= high - low + tol
        else:
            inside &= (coords >= low - tol) & (coords <= high + tol)
    if not inside.any():
        raise ValueError(f"region {region!r} contains no grid node")
    return inside.astype(np.float64)


def region_tracking_cost(
    grid: Grid,
    regions,
    *,
    kappa: float,
    n_channels: int = 1,
    channel: int = 0,
    terminal_kappa: float = 0.0,
) -> TrackingCost:
    """Tracking of piecewise-constant targets on boxes: ``regions = [(box, target), ...]``.

    ``box`` is as in :func:`region_mask`; ``target`` the desired value of ``channel`` (one of
    ``0 .. n_channels - 1``) there.
    Weight ``kappa`` on the union of boxes; ``terminal_kappa`` adds the same term at ``T``.
    """
    _checks.positive("kappa", kappa)
    _checks.non_negative("terminal_kappa", terminal_kappa)
    _checks.positive_int("n_channels", n_channels)
    _checks.bounded_int("channel", channel, 0, n_channels - 1)
    mask = np.zeros((n_channels, *grid.shape))
    target = np.zeros((n_channels, *grid.shape))
    for box, value in regions:
        inside = region_mask(grid, box).astype(bool)
        mask[channel][inside] = 1.0
        target[channel][inside] = value
    terminal = terminal_kappa * mask if terminal_kappa > 0 else None
    return TrackingCost(grid, target, kappa * mask, terminal_weight=terminal)
