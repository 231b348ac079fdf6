"""The stochastic convection–diffusion–reaction equation in 1D: a linear, possibly unstable
transport model.

    du = (D u_xx - c u_x + r u) dt + Phi dt + rho^{-1/2} dW,

on a 1D grid of any boundary kind (periodic in controlgym's version). On a periodic grid the
Fourier mode ``e^{i q x}`` has the eigenvalue ``r - D q^2 - i c q``: with ``r > 0`` the modes
``q < sqrt(r / D)`` grow while they travel at speed ``c``, so a controller works against a
growing disturbance that the flow carries downstream.

Discretisation: ``u_xx`` the standard second difference, ``u_x`` the central difference (so the
discrete modes travel at ``c sin(q dx) / (q dx)``, within 1 % of ``c`` for ``q dx < 0.25``). The
whole equation is linear; the default scheme ``"etd1"`` takes it exactly through the matrix
exponential of its (dense: advection is not diagonal in a real basis) operator, so the
deterministic decay and growth are the physical ones and only the noise is discretised
(:mod:`stso_jax.spde.base`; states of at most 2048 values). ``"semi_implicit"`` is backward
Euler, whose numerical damping ``~ dt |lambda|^2 / 2`` would do part of a controller's work.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from stso_jax import _checks
from stso_jax.grid import Grid, check_grid
from stso_jax.operators import derivative, laplacian
from stso_jax.spde.base import AbstractSPDE, parse_initial


class ConvectionDiffusionReaction(AbstractSPDE):
    """Stochastic ``u_t = D u_xx - c u_x + r u + Phi + rho^{-1/2} dW/dt`` on a 1D grid.

    Args:
        grid: 1D grid (homogeneous boundary values on walls).
        dt: time step (> 0).
        diffusivity: ``D`` (> 0), in length^2 / time.
        velocity: ``c`` (finite), in length / time.
        reaction: ``r`` (finite), per unit time; ``r > 0`` destabilises the long waves.
        initial: ``u_0`` — None for zero, a field of shape ``grid.shape``, or ``key -> field``.
        scheme: ``"etd1"`` (default; exact for this linear equation), ``"etdrk2"`` (the same
            step here), ``"semi_implicit"`` or ``"explicit"`` (:mod:`stso_jax.spde.base`).
    """

    def __init__(
        self,
        grid: Grid,
        dt: float,
        *,
        diffusivity: float = 0.01,
        velocity: float = 0.5,
        reaction: float = 1.0,
        initial: np.ndarray | Callable[[jax.Array], jax.Array] | None = None,
        scheme: str = "etd1",
    ):
        check_grid(grid, "ConvectionDiffusionReaction", ndim=1)
        self.diffusivity = float(_checks.positive("diffusivity", diffusivity))
        self.velocity = float(_checks.finite("velocity", velocity))
        self.reaction = float(_checks.finite("reaction", reaction))
        self.initial = parse_initial(initial, grid.shape)
        super().__init__(grid, dt, scheme=scheme)

    def linear(self, x):
        u = x[0]
        transport = self.diffusivity * laplacian(u, self.grid) - self.velocity * derivative(
            u, self.grid
        )
        return (transport + self.reaction * u)[None]

    def max_stable_dt(self):
        return self.grid.dx**2 / (2 * self.diffusivity)
