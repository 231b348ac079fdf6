"""The stochastic Allen–Cahn equation: a bistable reaction–diffusion field.

    du = (eps Δu + u - u^3) dt + Phi dt + rho^{-1/2} dW,

on a 1D, 2D or 3D grid with any boundary. ``u = +-1`` are the stable phases and ``u = 0`` is
unstable (growth rate 1); two phases meet in a wall ``u = tanh(x / sqrt(2 eps))`` of width
``sqrt(2 eps)``. In 1D a domain of one phase between two walls at distance ``d`` shrinks only
through the walls' exponentially weak attraction (``~ exp(-sqrt(2) d / sqrt(eps))``), so once a
controller has switched a region it holds itself for long times.

Discretisation: diffusion (the standard Laplacian) implicit or exponential, the reaction
``u - u^3`` explicit. The explicit reaction is stable at the phases for ``dt <= 1``
(``f'(+-1) = -2``); the explicit scheme also needs ``dt <= dx^2 / (2 d eps)``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from stso_jax import _checks
from stso_jax.grid import Grid, check_grid
from stso_jax.operators import laplacian
from stso_jax.spde.base import AbstractSPDE, parse_initial


class AllenCahnEquation(AbstractSPDE):
    """Stochastic Allen–Cahn equation ``u_t = eps Δu + u - u^3 + Phi + rho^{-1/2} dW/dt``.

    Args:
        grid: 1D, 2D or 3D grid of any boundary kind (homogeneous boundary values).
        dt: time step (> 0, <= 1).
        diffusivity: ``eps`` (> 0), in length^2 / time.
        initial: ``u_0`` — None for zero, a field of shape ``grid.shape``, or ``key -> field``.
        scheme: ``"semi_implicit"`` (default), ``"explicit"``, ``"etd1"`` or ``"etdrk2"``
            (:mod:`stso_jax.spde.base`).
    """

    def __init__(
        self,
        grid: Grid,
        dt: float,
        *,
        diffusivity: float = 1e-3,
        initial: np.ndarray | Callable[[jax.Array], jax.Array] | None = None,
        scheme: str = "semi_implicit",
    ):
        check_grid(grid, "AllenCahnEquation")
        self.diffusivity = float(_checks.positive("diffusivity", diffusivity))
        reason = "2 / |f'(+-1)| (stability of the explicit reaction at u = +-1)"
        _checks.dt_limit(dt, 1.0, reason)
        self.initial = parse_initial(initial, grid.shape)
        super().__init__(grid, dt, scheme=scheme)

    def linear(self, x):
        return self.diffusivity * laplacian(x[0], self.grid)[None]

    def nonlinear(self, t, x):
        return x - x**3

    def max_stable_dt(self):
        return min(min(self.grid.spacing) ** 2 / (2 * self.grid.ndim * self.diffusivity), 1.0)
