"""Actuators: how ``N`` control signals become a force field ``Phi`` on the grid.

Linear actuation (paper eq. finite_actuation): ``Phi_n(xi) = sum_i m_i(xi; x) u_{n,i}`` with
``u_n = gain * policy(X_n)``. The footprints ``m_i`` depend on the actuator parameters, which
live in the design pytree as ``{"position": (N, ndim), "width": (N,)}`` (same length units as
the grid). With the Gram matrix ``M_ik = sum_j m_i(xi_j) m_k(xi_j) dV`` and the projections
``b_{n,i} = sum_j m_i(xi_j) dW_n(j) dV`` the Girsanov terms are exact quadratures:

    N = sum_n sum_j Phi_n(j) dW_n(j) dV = sum_n u_n . b_n,
    P = sum_n sum_j Phi_n(j)^2 dV dt   = sum_n u_n^T M u_n dt.

An actuation model is static (grid, count, gain, initial box); its parameters are traced. The
engine calls :meth:`AbstractActuation.prepare` once per rollout and
:meth:`AbstractActuation.force` once per step, so nonlinear actuation (forces that depend on the
state, e.g. a muscle changing rest lengths) fits the same interface.
"""

from __future__ import annotations

import abc
import dataclasses
import math
import warnings
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax import _checks
from stso_jax.grid import Grid, check_grid
from stso_jax.placement import PLACEMENTS, even_nodes, even_positions

Params = dict


@dataclasses.dataclass(frozen=True)
class ActuatorParameter:
    """How one actuator parameter of the design (``design["actuators"][name]``) is learned.

    Attributes:
        learning_rate: the :class:`~stso_jax.config.OptimizerConfig` field that sets its Adam
            learning rate (``"position_lr"``), or a default rate (a float) that
            ``OptimizerConfig.learning_rates[name]`` overrides.
        constraint: ``"grid"`` (kept on grid nodes by the grid snap, clipped or wrapped to the
            domain), ``"min_width"`` (kept at or above ``OptimizerConfig.min_width``) or None.
    """

    learning_rate: str | float = 0.0
    constraint: str | None = None

    def __post_init__(self):
        if self.constraint not in (None, "grid", "min_width"):
            raise ValueError(
                f"constraint must be 'grid', 'min_width' or None, got {self.constraint!r}"
            )


#: The parameters of :meth:`AbstractActuation.parameters`: position (on the grid) and width
#: (at least ``min_width``); also the optimiser's default (:func:`stso_jax.optim.make_optimizer`).
DEFAULT_PARAMETERS = {
    "position": ActuatorParameter("position_lr", "grid"),
    "width": ActuatorParameter("width_lr", "min_width"),
}


class AbstractActuation(abc.ABC):
    """Static description of ``n_actuators`` actuators on ``grid``.

    Args:
        grid: the grid the positions snap to (the SPDE's grid, or a particle lattice).
        n_actuators: N >= 1.
        gain: fixed scale on the policy output, ``u = gain * policy(X)`` (> 0).
        width: initial footprint width (> 0, length units).
        init_low, init_high: initial positions are drawn uniformly in
            ``[init_low * L, init_high * L]`` per axis (fractions of the side lengths, in [0, 1]),
            then clipped to the node range (wrapped into ``[0, L)`` on a periodic axis).
        placement: ``"random"`` (the draw above) or ``"even"``: at the centres of equal
            segments of the whole domain (:func:`~stso_jax.placement.even_positions`; the box
            is not used).
        n_noise_channels: number of channels the force has (``len(spde.noise_channels)``).
        channel: which of those channels the footprint force enters.
    """

    def __init__(
        self,
        grid: Grid,
        n_actuators: int,
        *,
        gain: float = 1.0,
        width: float | None = None,
        init_low: float = 0.4,
        init_high: float = 0.6,
        n_noise_channels: int = 1,
        channel: int = 0,
        placement: str = "random",
    ):
        check_grid(grid, type(self).__name__)
        self.grid = grid
        self.n_actuators = _checks.positive_int("n_actuators", n_actuators)
        self.gain = float(_checks.positive("gain", gain))
        self.width = float(_checks.positive("width", width if width is not None else 2 * grid.dx))
        _checks.init_box(init_low, init_high)
        self.init_low, self.init_high = float(init_low), float(init_high)
        self.n_noise_channels = _checks.positive_int("n_noise_channels", n_noise_channels)
        if not 0 <= channel < n_noise_channels:
            raise ValueError(
                f"channel must be in [0, {n_noise_channels - 1}], got {channel}: it counts the "
                f"force's {n_noise_channels} channel(s), the SPDE's noise_channels in their "
                "order, not the state's channels (with noise_channels=(1,) the state's channel "
                "1 is the force's channel 0; n_noise_channels=len(noise_channels))"
            )
        self.channel = channel
        self.placement = _checks.one_of("placement", placement, PLACEMENTS)
        if placement == "even":
            even_positions(grid, self.n_actuators)  # checks the count before any tracing

    @property
    def force_shape(self) -> tuple[int, ...]:
        """Shape of ``Phi``: ``(n_noise_channels, *grid.shape)``."""
        return (self.n_noise_channels, *self.grid.shape)

    def parameters(self) -> dict[str, ActuatorParameter]:
        """The learnable parameters :meth:`init_params` returns, and how each is learned: the
        optimiser's groups, the metrics columns and the evaluation follow this. A subclass with
        a parameter of its own adds it here, in :meth:`init_params` and where it is used."""
        return dict(DEFAULT_PARAMETERS)

    def init_params(self, key: jax.Array) -> Params:
        """Initial parameters: positions by ``placement`` (uniform in the initial box, or
        evenly spaced, on the nodes of :func:`~stso_jax.placement.even_nodes`; ``key`` unused
        then), all widths ``width``."""
        if self.placement == "even":
            even = even_nodes(self.grid, self.n_actuators)
            position = self.grid.clip(jnp.asarray(even, dtype=jnp.zeros(()).dtype))
        else:
            lengths = jnp.asarray(self.grid.lengths)
            unit = jax.random.uniform(
                key,
                (self.n_actuators, self.grid.ndim),
                minval=self.init_low,
                maxval=self.init_high,
            )
            position = self.grid.clip(unit * lengths)
        width = jnp.full((self.n_actuators,), self.width, dtype=position.dtype)
        return {"position": position, "width": width}

    def check_params(self, params: Params) -> None:
        """Host-side check of concrete parameters; raises ``ValueError`` naming the problem."""
        position = np.asarray(params["position"])
        _checks.shape("actuators.position", position.shape, (self.n_actuators, self.grid.ndim))
        inside = self.grid.contains(position)
        if not np.all(inside):
            outside = np.flatnonzero(~inside)
            shown = ", ".join(
                f"{i}: ({', '.join(f'{v:.6g}' for v in position[i])})" for i in outside[:3]
            )
            more = f" and {len(outside) - 3} more" if len(outside) > 3 else ""
            raise ValueError(
                "actuators.position must lie inside the grid's node range, "
                f"{self.grid.describe_domain()}; outside: actuator {shown}{more}"
            )
        width = np.asarray(params["width"])
        _checks.shape("actuators.width", width.shape, (self.n_actuators,))
        if not np.all(width > 0):
            raise ValueError(f"actuators.width must be > 0, got {width.tolist()}")

    @abc.abstractmethod
    def prepare(self, params: Params):
        """Per-rollout precomputation from the (traced) parameters, e.g. the footprints."""

    @abc.abstractmethod
    def force(self, prepared, u: jax.Array, x: jax.Array) -> jax.Array:
        """``Phi`` of shape ``force_shape`` from controls ``u`` (N,) (gain applied) and state x."""


class FootprintActuation(AbstractActuation):
    """Linear actuation ``Phi = m(x)^T u`` on one channel; subclasses define the footprint.

    :attr:`linear_force` declares that :meth:`force` is that ``m^T u`` (what modal rollouts
    and the exact LQ baselines rely on); a subclass that overrides :meth:`force` is False
    unless it declares the attribute itself.
    """

    linear_force: ClassVar[bool] = True

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "force" in cls.__dict__ and "linear_force" not in cls.__dict__:
            cls.linear_force = False

    @abc.abstractmethod
    def footprints(self, params: Params) -> jax.Array:
        """``m``, shape ``(N, *grid.shape)``."""

    def prepare(self, params):
        return self.footprints(params)

    def force(self, prepared, u, x):
        field = jnp.tensordot(u, prepared, axes=1)
        return jnp.zeros(self.force_shape, field.dtype).at[self.channel].set(field)


def footprint_offsets(grid: Grid, position: jax.Array) -> jax.Array:
    """``xi_j - x_i`` from every actuator to every node: positions ``(N, ndim)`` ->
    ``(N, *grid.shape, ndim)``, in the positions' dtype.

    On a periodic axis the offset is the minimum image (:meth:`~stso_jax.grid.Grid.
    minimum_image`, in ``[-L/2, L/2]``), so a footprint wraps round the domain: an actuator at
    ``x = 0`` weighs the nodes at ``dx`` and ``L - dx`` alike. Only the nearest image counts,
    which is the periodic footprint as long as it is negligible at distance ``L / 2`` (a
    Gaussian of width ``s <= L / 8`` is below ``e^-8`` there).
    """
    points = jnp.asarray(grid.points, dtype=position.dtype)
    offset = points[None] - position.reshape((position.shape[0],) + (1,) * grid.ndim + (-1,))
    return grid.minimum_image(offset)


class GaussianActuation(FootprintActuation):
    """``m_i(xi) = exp(-|xi - x_i|^2 / (2 s_i^2))``: smooth in positions and widths; on a
    periodic axis ``xi - x_i`` is the minimum image (:func:`footprint_offsets`).

    Arguments as :class:`AbstractActuation`: ``width`` (the initial ``s_i``) in length units,
    ``init_low`` / ``init_high`` in fractions of the side lengths.

    Warns (``UserWarning``) for a width under a quarter of the largest node spacing, where the
    footprint is below ``e^-8`` at the next node and so gives its position next to no gradient
    (often a width meant as a fraction of the domain), for one of at least the longest side,
    where a footprint is over 0.61 of its peak along every axis, and for one over
    ``L / 8`` on a periodic axis of side ``L``, where the nearest image no longer stands for
    the periodic footprint (:func:`footprint_offsets`)."""

    def __init__(self, grid: Grid, n_actuators: int, **kwargs):
        super().__init__(grid, n_actuators, **kwargs)
        spacing = max(grid.spacing)
        if self.width < spacing / 4:
            warnings.warn(
                f"width={self.width:g} is under a quarter of the node spacing {spacing:g}: "
                "each footprint is one node (below e^-8 at the next), so its position gets "
                "next to no gradient; width is in length units (the domain's sides are "
                f"{', '.join(f'{side:g}' for side in grid.lengths)})",
                stacklevel=2,
            )
        longest = max(grid.lengths)
        if self.width >= longest:
            warnings.warn(
                f"width={self.width:g} is not below the domain's longest side {longest:g}: "
                "each footprint keeps over 0.61 of its peak along every axis (e^-1/2 a side "
                "away), so the actuators push the field nearly alike and their positions get "
                "little gradient; width is in length units, not a fraction of the domain",
                stacklevel=2,
            )
        for axis, (side, kind) in enumerate(zip(grid.lengths, grid.boundaries)):
            if kind == "periodic" and self.width > side / 8:
                warnings.warn(
                    f"width={self.width:g} is over L/8 = {side / 8:g} on periodic axis "
                    f"{axis}: a footprint counts only its nearest image, so it has a kink "
                    f"(weight {math.exp(-(side**2) / (8 * self.width**2)):.2g}) half the "
                    "domain away from its actuator",
                    stacklevel=2,
                )

    def footprints(self, params):
        offset = footprint_offsets(self.grid, params["position"])
        width = params["width"].reshape((self.n_actuators,) + (1,) * self.grid.ndim)
        return jnp.exp(-jnp.sum(offset**2, axis=-1) / (2.0 * width**2))


class IndicatorActuation(FootprintActuation):
    """``m_i(xi) = 1`` if ``max_k |xi_k - x_ik| <= s_i`` else 0 (a box of half-width ``s_i``;
    on a periodic axis ``xi - x_i`` is the minimum image, :func:`footprint_offsets`). Arguments
    as :class:`AbstractActuation` (``width`` in length units, the init box in fractions).

    Piecewise constant in the parameters: its gradient with respect to positions and widths is
    zero almost everywhere, so only a gradient-free or grid-snapped search moves such actuators.
    """

    def footprints(self, params):
        offset = footprint_offsets(self.grid, params["position"])
        width = params["width"].reshape((self.n_actuators,) + (1,) * self.grid.ndim)
        inside = jnp.max(jnp.abs(offset), axis=-1) <= width * (1 + 1e-6)
        return inside.astype(offset.dtype)


def gram_matrix(footprints: jax.Array, dV: float) -> jax.Array:
    """``M_ik = sum_j m_i(xi_j) m_k(xi_j) dV``; footprints ``(N, *grid)`` -> ``(N, N)``."""
    flat = footprints.reshape(footprints.shape[0], -1)
    return flat @ flat.T * dV


def energy_gram(footprints: jax.Array, dV: float, covariance=None) -> jax.Array:
    """The Gram matrix of the control's energy, ``P = sum_n u_n^T M u_n dt``, under the noise:
    :func:`gram_matrix` under white noise (``covariance`` None), and under Q-Wiener noise of a
    :class:`~stso_jax.coloured_noise.SpectralCovariance` the Cameron–Martin one,
    ``M_ik = <Q^{-1/2} m_i, Q^{-1/2} m_k> dV``; footprints ``(N, *grid)`` -> ``(N, N)``."""
    if covariance is None:
        return gram_matrix(footprints, dV)
    return gram_matrix(covariance.inverse_sqrt_coefficients(footprints), dV)


def project(footprints: jax.Array, field: jax.Array, dV: float) -> jax.Array:
    """``b_i = sum_j m_i(xi_j) field(j) dV``; footprints ``(N, *grid)``, field ``grid`` -> (N,)."""
    flat = footprints.reshape(footprints.shape[0], -1)
    return flat @ field.reshape(-1) * dV
