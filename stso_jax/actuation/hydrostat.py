"""Muscular-hydrostat actuation of the soft limb: muscles change the lattice's rest lengths.

Actuator ``i`` sits on a particle (its position snaps to the limb grid, whose nodes are the free
particles' rest positions). Its control ``u_i`` (gain applied, a dimensionless strain) spreads
to the particles with a Gaussian footprint ``m_i(r_p) = exp(-|r_p - x_i|^2 / (2 s_i^2))`` (for
the default ``s = l / 2``: weight 1 on its own particle, ``e^-2 = 0.14`` on the four nearest),
which makes the loss differentiable in the positions. The particle activation

    a_p = a_max tanh( sum_i m_i(r_p) u_i / a_max )

(smoothly saturated so rest lengths stay within ``l (1 +- 2 a_max)`` and the explicit step within
its stability limit) shortens every horizontal member at ``p`` and lengthens every vertical
member at ``p`` by the same amount ``a_p l``:

    L_h((i, j)-(i+1, j)) = l (1 - a_ij - a_i+1,j),   L_v((i, j)-(i, j+1)) = l (1 + a_ij + a_i,j+1).

With the lattice's tributary weights (:mod:`stso_jax.spde.soft_limb`) the weighted eigenstrain
of every particle is trace-free (an interior particle: two horizontal and two vertical members
of weight ``l^2``; an edge particle: two horizontal of weight ``l^2 / 2`` and one vertical of
weight ``l^2``; and so on), so the enclosed area changes only at second order in ``a`` when the
limb is held statically determinately (tested). The clamped root adds a reaction: for patterns
that are not up-down antisymmetric it gives a first-order area change that decays away from the
root (see docs/results_2d.md).

The force field enters the velocity channels as a force density,

    Phi(x, u) = (F_elastic(x; L(a)) - F_elastic(x; L(0))) / A_p        (2, nx, ny),

``A_p`` the particle's tributary area, so ``G Phi dt = (Delta F / m_p) dt`` and the engine's
Girsanov quadratures ``N = <Phi, dW> dV``, ``P = |Phi|^2 dV dt`` apply unchanged.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from stso_jax import _checks
from stso_jax.actuation.footprints import AbstractActuation, GaussianActuation, Params
from stso_jax.spde.soft_limb import SoftLimb


def rest_lengths(activation: jax.Array, spacing: float) -> tuple[jax.Array, jax.Array]:
    """Member rest lengths from the free particles' activation ``(nx, ny)``.

    The root column has zero activation. Returns horizontal ``(nx, ny)`` and vertical
    ``(nx + 1, ny - 1)`` rest lengths (the layout of :func:`~stso_jax.spde.soft_limb.members`).
    """
    full = jnp.concatenate([jnp.zeros_like(activation[:1]), activation], axis=0)
    horizontal = spacing * (1.0 - full[:-1] - full[1:])
    vertical = spacing * (1.0 + full[:, :-1] + full[:, 1:])
    return horizontal, vertical


class HydrostatActuation(AbstractActuation):
    """``n_actuators`` muscles on the particles of ``limb`` (see the module docstring).

    Args:
        limb: the soft limb SPDE (its grid is the snap grid).
        n_actuators: N >= 1.
        gain: scale from policy output to strain command ``u`` (> 0).
        width: footprint width ``s`` (> 0, length units); default half the spacing.
        max_activation: saturation ``a_max`` of the particle activation, in (0, 0.25).
    """

    def __init__(
        self,
        limb: SoftLimb,
        n_actuators: int,
        *,
        gain: float = 1.0,
        width: float | None = None,
        max_activation: float = 0.1,
    ):
        if not isinstance(limb, SoftLimb):
            raise ValueError(f"limb must be a SoftLimb, got {type(limb).__name__}")
        if not 0.0 < max_activation < 0.25:
            raise ValueError(
                f"max_activation must be in (0, 0.25) (rest lengths l (1 +- 2 a_max) stay "
                f"positive and within the stability margin), got {max_activation!r}"
            )
        width = 0.5 * limb.spacing if width is None else width
        super().__init__(
            limb.grid,
            n_actuators,
            gain=gain,
            width=width,
            init_low=0.0,
            init_high=1.0,
            n_noise_channels=2,
        )
        self.limb = limb
        self.max_activation = float(max_activation)
        self._gaussian = GaussianActuation(limb.grid, n_actuators, width=self.width)

    def init_params(self, key: jax.Array) -> Params:
        """Positions uniform over the body: over the free particles' cells, clipped to the
        node range, so that after snapping every particle is equally likely."""
        half = 0.5 * jnp.asarray(self.grid.spacing)
        low = jnp.asarray(self.grid.lower) - half
        high = jnp.asarray(self.grid.upper) + half
        unit = jax.random.uniform(key, (self.n_actuators, 2))
        position = jnp.clip(low + unit * (high - low), self.grid.lower, self.grid.upper)
        return {"position": position, "width": jnp.full((self.n_actuators,), self.width)}

    def prepare(self, params: Params) -> jax.Array:
        """The footprints ``m``, ``(N, nx, ny)``."""
        return self._gaussian.footprints(params)

    def activation(self, footprints: jax.Array, u: jax.Array) -> jax.Array:
        """``a = a_max tanh(m^T u / a_max)``, ``(nx, ny)``."""
        raw = jnp.tensordot(u, footprints.astype(u.dtype), axes=1)
        return self.max_activation * jnp.tanh(raw / self.max_activation)

    def force(self, prepared, u, x):
        """``Phi`` of shape ``(2, nx, ny)``: the change of the elastic force density."""
        _checks.shape("x", x.shape, self.limb.state_shape)
        limb = self.limb
        d, v = x[:2], x[2:]
        rest_h, rest_v = rest_lengths(self.activation(prepared, u), limb.spacing)
        actuated = limb.forces(d, v, rest_h, rest_v, damping=False)
        passive = limb.forces(d, v, damping=False)
        area = jnp.asarray(limb.weights["particle"][1:], d.dtype)
        return (actuated - passive) / area
