"""The stochastic Cahn–Hilliard equation: phase separation that conserves mass.

    du = Δ(u^3 - u - gamma Δu) dt + Phi dt + rho^{-1/2} dW,

on a 1D, 2D or 3D grid, periodic or with zero-flux (Neumann) walls. A uniform mixture
``|u| < 1 / sqrt(3)`` is unstable (spinodal decomposition: mode ``q`` grows at
``q^2 - gamma q^4``, fastest at ``q = 1 / sqrt(2 gamma)``), separates into domains of the phases
``u ~ +-1`` with walls of width ``~ sqrt(2 gamma)``, which then coarsen ever more slowly. Every
term of the deterministic equation is a Laplacian, so ``sum_j u_j dV`` changes only through
the impulse: the additive noise and control here are not conservative, and move the mean.

Discretisation (the usual stabilised split, Zhu, Chen & Shen 1999): with ``s >= 0``,

    A u = (s - 1) Δu - gamma Δ²u   (exponential or implicit),
    F(u) = Δ(u^3 - s u)             (explicit),

which is the same equation; ``s = 2`` keeps the explicit part's derivative ``3 u^2 - s``
within reach of the implicit diffusion near the phases, so ETD steps of ``dt ~ 100`` times the
explicit limit ``dx^4 / (32 gamma)`` (1D: ``dx^4 / (8 gamma)``) run (tests/test_schemes.py). On
walls ``Δ²`` is the homogeneous Laplacian applied twice (``u_x = 0``, ``(Δu)_x = 0``).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from stso_jax import _checks
from stso_jax.grid import Grid, check_grid
from stso_jax.operators import biharmonic, laplacian
from stso_jax.spde.base import AbstractSPDE, parse_initial


class CahnHilliardEquation(AbstractSPDE):
    """Stochastic Cahn–Hilliard equation ``u_t = Δ(u^3 - u - gamma Δu) + Phi +
    rho^{-1/2} dW/dt``.

    Args:
        grid: 1D, 2D or 3D grid, periodic or Neumann on each axis.
        dt: time step (> 0).
        gamma: ``gamma`` (> 0), the square of the wall-width scale, in length^2.
        stabilisation: ``s >= 0`` of the split (module docstring).
        initial: ``u_0`` — None for zero, a field of shape ``grid.shape``, or ``key -> field``.
        scheme: ``"etdrk2"`` (default), ``"etd1"``, ``"semi_implicit"`` or ``"explicit"``
            (:mod:`stso_jax.spde.base`).
    """

    def __init__(
        self,
        grid: Grid,
        dt: float,
        *,
        gamma: float = 1e-3,
        stabilisation: float = 2.0,
        initial: np.ndarray | Callable[[jax.Array], jax.Array] | None = None,
        scheme: str = "etdrk2",
    ):
        check_grid(grid, "CahnHilliardEquation")
        if "dirichlet" in grid.boundaries:
            raise ValueError(
                f"CahnHilliardEquation needs periodic or neumann axes, got {grid.boundary!r}"
            )
        self.gamma = float(_checks.positive("gamma", gamma))
        self.stabilisation = float(_checks.non_negative("stabilisation", stabilisation))
        self.initial = parse_initial(initial, grid.shape)
        super().__init__(grid, dt, scheme=scheme)

    def linear(self, x):
        u = x[0]
        s = self.stabilisation
        return ((s - 1.0) * laplacian(u, self.grid) - self.gamma * biharmonic(u, self.grid))[None]

    def nonlinear(self, t, x):
        u = x[0]
        return laplacian(u**3 - self.stabilisation * u, self.grid)[None]

    def max_stable_dt(self):
        h = min(self.grid.spacing)
        return h**4 / (8 * self.grid.ndim**2 * self.gamma)
