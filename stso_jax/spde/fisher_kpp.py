"""The stochastic Fisher–KPP equation: logistic growth that spreads by diffusion.

    du = (D Δu + f(u)) dt + Phi dt + rho^{-1/2} dW,    f(u) = r u (1 - u)  for u >= 0,

on a 1D, 2D or 3D grid with any boundary. ``u = 1`` (the carrying capacity) is stable,
``u = 0`` unstable (growth rate ``r``); a population invades empty space as a front of the
minimal speed ``c = 2 sqrt(r D)``, width about ``sqrt(D / r)``.

With additive noise or a control that removes population, ``u`` can become negative, where
the logistic term ``r u (1 - u)`` would drive it further down as ``u_t ~ -r u^2``: a blow-up in
finite time. Below 0 the reaction is therefore continued by its linearisation,

    f(u) = r u (1 - max(u, 0)),

which is the logistic term for every density ``u >= 0``, continuously differentiable at 0
(``f'(0) = r`` from both sides), and makes a negative excursion grow like ``e^{r t}`` instead
of exploding, so a controller (and its gradient) can still bring it back.

Discretisation: diffusion implicit or exponential, the reaction explicit, stable at ``u = 1``
for ``dt <= 2 / r``; the explicit scheme also needs ``dt <= dx^2 / (2 d D)``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax import _checks
from stso_jax.grid import Grid, check_grid
from stso_jax.operators import laplacian
from stso_jax.spde.base import AbstractSPDE, parse_initial


class FisherKPPEquation(AbstractSPDE):
    """Stochastic Fisher–KPP equation ``u_t = D Δu + r u (1 - max(u, 0)) + Phi +
    rho^{-1/2} dW/dt`` (the logistic term for ``u >= 0``; module docstring).

    Args:
        grid: 1D, 2D or 3D grid of any boundary kind (homogeneous boundary values).
        dt: time step (> 0, <= 2 / r).
        diffusivity: ``D`` (> 0), in length^2 / time.
        rate: ``r`` (> 0), per unit time.
        initial: ``u_0`` — None for zero, a field of shape ``grid.shape``, or ``key -> field``.
        scheme: ``"semi_implicit"`` (default), ``"explicit"``, ``"etd1"`` or ``"etdrk2"``
            (:mod:`stso_jax.spde.base`).
    """

    def __init__(
        self,
        grid: Grid,
        dt: float,
        *,
        diffusivity: float = 1.0,
        rate: float = 1.0,
        initial: np.ndarray | Callable[[jax.Array], jax.Array] | None = None,
        scheme: str = "semi_implicit",
    ):
        check_grid(grid, "FisherKPPEquation")
        self.diffusivity = float(_checks.positive("diffusivity", diffusivity))
        self.rate = float(_checks.positive("rate", rate))
        reason = "2 / rate (stability of the explicit reaction at u = 1)"
        _checks.dt_limit(dt, 2.0 / self.rate, reason)
        self.initial = parse_initial(initial, grid.shape)
        super().__init__(grid, dt, scheme=scheme)

    def linear(self, x):
        return self.diffusivity * laplacian(x[0], self.grid)[None]

    def reaction(self, u: jax.Array) -> jax.Array:
        """``f(u) = r u (1 - max(u, 0))``, pointwise."""
        return self.rate * u * (1.0 - jnp.maximum(u, 0.0))

    def nonlinear(self, t, x):
        return self.reaction(x)

    def max_stable_dt(self):
        return min(
            min(self.grid.spacing) ** 2 / (2 * self.grid.ndim * self.diffusivity), 2.0 / self.rate
        )
