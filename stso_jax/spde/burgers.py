"""The stochastic viscous Burgers equation in 1D (paper eq. supeq:BurgersSPDE).

    dh = (eps h_xx - h h_x) dt + Phi dt + rho^{-1/2} dW,    h = g at the ends

Discretisation. Diffusion is the standard second difference, taken implicitly; advection is
written in conservative form ``h h_x = (h^2 / 2)_x`` with the central flux
``F_{j+1/2} = (h_j^2 + h_{j+1}^2) / 4``, taken explicitly:

    (h h_x)_j ~ (F_{j+1/2} - F_{j-1/2}) / dx = (h_{j+1}^2 - h_{j-1}^2) / (4 dx),

with the boundary vertices (``h = g``) as ghost nodes. Why this form: it is second order like
the plain central difference ``h_j (h_{j+1} - h_{j-1}) / 2 dx``, but the sum ``sum_j h_j dx``
changes only through the two boundary fluxes, so steep fronts the controller builds travel at
the right (Rankine–Hugoniot) speed; first-order upwinding would add a numerical viscosity
``|h| dx / 2`` (0.015 at ``|h| = 2`` on burgers1d's grid, 15 % of its ``eps``) and blur the
targets.

Limits (checked at construction for a bound ``U >= max |h|`` the user states, ``max_speed``):

* cell Péclet number ``U dx / (2 eps) <= 1`` — above it the central flux gives a discrete
  solution that oscillates node to node (refine the grid or use a larger viscosity);
* ``dt <= dx / U`` — the CFL condition of the explicit advection (information crosses at
  most one cell per step). With the Péclet bound it implies ``dt U^2 <= 2 eps``, the von
  Neumann condition of explicit central advection with implicit diffusion at frozen speed
  ``U``: a Fourier mode ``theta`` is multiplied by
  ``(1 - i c sin theta) / (1 + 4 d sin^2(theta / 2))`` with ``c = U dt / dx``,
  ``d = eps dt / dx^2``, of modulus <= 1 for every ``theta`` iff ``c^2 <= 2 d``;
* for the explicit scheme also ``dt <= dx^2 / (2 eps)`` (explicit diffusion).

``max_speed`` is a promise about the solution, not enforced along a rollout: noise and control
can push ``|h|`` past it, and well past it (CFL number > 1) the explicit advection overflows.
Choose it with a margin over the targets and the boundary values, and keep feedback gains
moderate (see :mod:`stso_jax.problems.burgers1d`).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax import _checks
from stso_jax.grid import Grid, check_grid
from stso_jax.operators import (
    BoundaryValues,
    boundary_pairs,
    laplacian,
    laplacian_boundary_term,
    pad,
)
from stso_jax.spde.base import AbstractSPDE, parse_initial


class BurgersEquation(AbstractSPDE):
    """Stochastic viscous Burgers equation ``h_t = eps h_xx - h h_x + Phi + rho^{-1/2} dW/dt``.

    Args:
        grid: 1D grid; its ``boundary`` picks Dirichlet (the paper's), Neumann or periodic ends.
        dt: time step (> 0), within the limits of the module docstring.
        viscosity: ``eps`` (> 0), in length^2 / time.
        boundary_values: Dirichlet values ``g`` (scalar or ``(left, right)``), Neumann fluxes,
            or 0 on a periodic grid (see :mod:`stso_jax.operators`). Default (None): ``g = 1``
            at both ends on a Dirichlet grid (the paper's), zero flux on a Neumann grid, and
            0 (no boundary) on a periodic one.
        max_speed: ``U`` (> 0), a bound on ``|h|`` used for the Péclet and time-step checks,
            in length / time; must be >= the largest ``|g|`` on a Dirichlet grid.
        initial: ``h_0`` — None for zero, a field of shape ``grid.shape``, or ``key -> field``.
        scheme: ``"semi_implicit"`` (diffusion implicit, advection explicit), ``"explicit"``,
            ``"etd1"`` or ``"etdrk2"`` (diffusion exact, advection explicit;
            :mod:`stso_jax.spde.base`).
    """

    def __init__(
        self,
        grid: Grid,
        dt: float,
        *,
        viscosity: float = 0.1,
        boundary_values: BoundaryValues | None = None,
        max_speed: float = 3.0,
        initial: np.ndarray | Callable[[jax.Array], jax.Array] | None = None,
        scheme: str = "semi_implicit",
    ):
        check_grid(grid, "BurgersEquation", ndim=1)
        self.viscosity = float(_checks.positive("viscosity", viscosity))
        self.max_speed = float(_checks.positive("max_speed", max_speed))
        if boundary_values is None:
            boundary_values = 1.0 if grid.boundary == "dirichlet" else 0.0
        self.boundary_values = boundary_pairs(grid, boundary_values)
        if grid.boundary == "dirichlet":
            largest = max(abs(v) for v in self.boundary_values[0])
            if self.max_speed < largest:
                raise ValueError(
                    f"max_speed must be >= the largest |boundary value| ({largest}), "
                    f"got {self.max_speed}"
                )
        dx = grid.dx
        peclet = self.max_speed * dx / (2 * self.viscosity)
        if peclet > 1:
            raise ValueError(
                f"the cell Péclet number max_speed * dx / (2 viscosity) must be <= 1 for the "
                f"central flux, got {peclet:.3g} (dx={dx:.4g}); refine the grid, raise "
                "viscosity or lower max_speed"
            )
        _checks.dt_limit(dt, dx / self.max_speed, "dx / max_speed (CFL limit of the advection)")
        self.initial = parse_initial(initial, grid.shape)
        super().__init__(grid, dt, scheme=scheme)
        self.boundary_forcing = laplacian_boundary_term(grid, self.boundary_values, self.viscosity)

    def advection(self, h: jax.Array) -> jax.Array:
        """``(h^2 / 2)_x`` by the central flux, boundary values as ghosts; ``h`` of grid shape."""
        p = pad(h, self.grid, 0, self.boundary_values)
        return (p[2:] ** 2 - p[:-2] ** 2) / (4.0 * self.grid.dx)

    def linear(self, x):
        return self.viscosity * laplacian(x[0], self.grid)[None]

    def nonlinear(self, t, x):
        forcing = jnp.asarray(self.boundary_forcing, x.dtype)
        return (forcing - self.advection(x[0]))[None]

    def max_stable_dt(self):
        return min(self.grid.dx**2 / (2 * self.viscosity), self.grid.dx / self.max_speed)
