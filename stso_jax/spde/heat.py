"""The stochastic heat equation in 1D, 2D or 3D.

    dh = eps Δh dt + Phi dt + rho^{-1/2} dW,    h = g on the boundary (or zero flux, or periodic)

discretised with the standard Laplacian (:func:`~stso_jax.operators.laplacian`) and stepped
semi-implicitly (unconditionally stable) or explicitly (stable for
``dt <= dx_min^2 / (2 d eps)`` in ``d`` dimensions).
On a Dirichlet grid the discrete Laplacian's eigenmodes are ``sin(k pi x_j / a)`` with
eigenvalues ``lambda_k = -(4 / dx^2) sin^2(k pi dx / (2 a))`` per axis, so a mode is multiplied
by ``1 / (1 - dt eps lambda_k)`` per semi-implicit step.

Implicit solves (``solver``): a dense inverse, the separable eigen-solve per axis
(:class:`~stso_jax.solvers.SeparableImplicitSolver`, ``4 N^{3/2}`` multiply-adds per step on a
square grid of ``N`` nodes) or the spectral solve
(:class:`~stso_jax.solvers.SpectralImplicitSolver`: sine, cosine or Fourier transforms per axis,
``O(N log N)`` where an axis is long enough for the FFT, see
:data:`~stso_jax.transforms.FFT_MIN_LENGTH`). ``"auto"`` takes the spectral solve from the grid
sizes of :func:`~stso_jax.solvers.use_spectral` on (where it is measured to be faster), the dense
inverse in 1D and the separable solve in 2D and 3D below them. The separable and the spectral solve
also give rollouts their modal coordinates (:attr:`HeatEquation.modal_solver`).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax import _checks
from stso_jax.grid import Grid, check_grid
from stso_jax.operators import (
    BoundaryValues,
    boundary_pairs,
    dense_matrix,
    laplacian,
    laplacian_boundary_term,
    second_difference_matrix,
)
from stso_jax.solvers import (
    DenseImplicitSolver,
    SeparableImplicitSolver,
    SpectralImplicitSolver,
    use_spectral,
)
from stso_jax.spde.base import AbstractSPDE, parse_initial
from stso_jax.transforms import SpectralBasis

SOLVERS = ("auto", "dense", "separable", "spectral")


class HeatEquation(AbstractSPDE):
    """Stochastic heat equation ``h_t = eps Δh + Phi + rho^{-1/2} dW/dt`` on a 1D, 2D or 3D
    grid.

    Args:
        grid: 1D, 2D or 3D grid; its ``boundary`` picks Dirichlet, Neumann or periodic ends
            (per axis if it is a tuple).
        dt: time step (> 0).
        diffusivity: ``eps`` (> 0), in length^2 / time.
        boundary_values: Dirichlet values or Neumann fluxes (see :mod:`stso_jax.operators`).
        initial: ``h_0`` — None for zero, a field of shape ``grid.shape``, or ``key -> field``
            for a random initial condition.
        scheme: ``"semi_implicit"``, ``"explicit"``, ``"etd1"`` or ``"etdrk2"``
            (:mod:`stso_jax.spde.base`; with ``F = 0`` the exponential schemes are exact in
            the deterministic part).
        solver: the implicit solve (module docstring): ``"auto"``, ``"dense"``,
            ``"separable"`` or ``"spectral"``.
    """

    constant_drift: ClassVar[bool] = True  # F is the boundary forcing, a constant

    def __init__(
        self,
        grid: Grid,
        dt: float,
        *,
        diffusivity: float = 1.0,
        boundary_values: BoundaryValues = 0.0,
        initial: np.ndarray | Callable[[jax.Array], jax.Array] | None = None,
        scheme: str = "semi_implicit",
        solver: str = "auto",
    ):
        self.diffusivity = float(_checks.positive("diffusivity", diffusivity))
        self.solver = _checks.one_of("solver", solver, SOLVERS)
        check_grid(grid, "HeatEquation")
        self.boundary_values = boundary_pairs(grid, boundary_values)
        self.initial = parse_initial(initial, grid.shape)
        super().__init__(grid, dt, scheme=scheme)
        self.boundary_forcing = laplacian_boundary_term(
            grid, self.boundary_values, self.diffusivity
        )

    def linear(self, x):
        return self.diffusivity * laplacian(x[0], self.grid)[None]

    def nonlinear(self, t, x):
        if self.boundary_forcing is None:  # bound to a traced diffusivity
            per = self._forcing_per_diffusivity
            if not np.any(per):
                return jnp.zeros_like(x)
            return jnp.broadcast_to(self.diffusivity * jnp.asarray(per, x.dtype), x.shape)
        if not np.any(self.boundary_forcing):
            return jnp.zeros_like(x)
        return jnp.broadcast_to(jnp.asarray(self.boundary_forcing, x.dtype), x.shape)

    def max_stable_dt(self):
        return min(self.grid.spacing) ** 2 / (2 * self.grid.ndim * self.diffusivity)

    def coefficients(self):
        return {"diffusivity": self.diffusivity}

    def _bound(self, values):
        """The diffusivity traced: the implicit solve is the eigen-solve of the Laplacian,
        ``Q diag(1 / (1 - dt eps lambda)) Q^T``, a differentiable function of ``eps`` (state
        coordinates; the boundary forcing scales with ``eps`` too)."""
        if self.scheme not in ("semi_implicit", "explicit"):
            raise ValueError(
                f"a traced diffusivity needs scheme 'semi_implicit' or 'explicit', got "
                f"{self.scheme!r}"
            )
        bound = copy.copy(self)
        eps = values.get("diffusivity", self.diffusivity)
        bound.diffusivity = eps
        bound.boundary_forcing = None
        bound._forcing_per_diffusivity = self.boundary_forcing / self.diffusivity
        if self.scheme == "semi_implicit":
            bound.implicit_solve = _EigenSolve(self._laplacian_eigen(), eps, self.dt)
        return bound

    def _laplacian_eigen(self) -> tuple[np.ndarray, np.ndarray]:
        """Eigenvalues and orthonormal eigenvectors of the grid's Laplacian (float64)."""
        if not hasattr(self, "_eigen"):
            matrix = dense_matrix(lambda x: laplacian(x[0], self.grid)[None], self.state_shape)
            self._eigen = np.linalg.eigh(0.5 * (matrix + matrix.T))
        return self._eigen

    def _without_forcing(self) -> bool:
        """``F = 0``: homogeneous boundary values and no subclass's term."""
        homogeneous = all(v == 0.0 for pair in self.boundary_values for v in pair)
        return homogeneous and self.constant_drift

    @property
    def modal_solver(self):
        solve = self.implicit_solve
        if (
            isinstance(solve, SeparableImplicitSolver | SpectralImplicitSolver)
            and self.boundary_forcing is not None
            and not np.any(self.boundary_forcing)
            and self.constant_drift  # F = 0: no subclass's term
        ):
            return solve
        return None

    def make_implicit_solver(self):
        kind = self.solver
        if kind == "auto":
            if self.grid.ndim == 1:
                modal = self._without_forcing()
                kind = "spectral" if use_spectral(self.grid, "dense", modal=modal) else "dense"
            else:
                kind = "spectral" if use_spectral(self.grid, "separable") else "separable"
        if kind == "spectral":
            basis = SpectralBasis(self.grid)
            symbol = self.diffusivity * basis.laplacian_symbol()
            return SpectralImplicitSolver(basis, symbol, self.dt)
        if kind == "dense":
            matrix = dense_matrix(self.linear, self.state_shape)
            return DenseImplicitSolver(matrix, self.dt, self.state_shape)
        matrices = [
            self.diffusivity * second_difference_matrix(self.grid, axis)
            for axis in range(self.grid.ndim)
        ]
        return SeparableImplicitSolver(matrices, self.dt, n_channels=1)


class _EigenSolve:
    """``rhs -> Q diag(1 / (1 - dt eps lambda)) Q^T rhs`` for a traced ``eps`` (one channel):
    the semi-implicit solve of a heat equation whose diffusivity is a design variable."""

    def __init__(self, eigen: tuple[np.ndarray, np.ndarray], diffusivity, dt: float):
        self.eigenvalues, self.basis = eigen
        self.diffusivity, self.dt = diffusivity, dt

    def __call__(self, rhs: jax.Array) -> jax.Array:
        q = jnp.asarray(self.basis, rhs.dtype)
        lam = jnp.asarray(self.eigenvalues, rhs.dtype)
        symbol = 1.0 / (1.0 - self.dt * self.diffusivity * lam)
        return (q @ (symbol * (q.T @ rhs.reshape(-1)))).reshape(rhs.shape)
