"""Spatially coloured (Q-Wiener) noise: a covariance diagonal in the grid's transform basis.

With ``W`` a cylindrical Wiener process and ``Q`` a symmetric positive definite covariance
operator, the noise of the SPDE becomes ``Q^{1/2} dW`` and the impulse of a step

    impulse_n = dt Phi_n + rho^{-1/2} Q^{1/2} dW_n.

Here ``Q = B diag(q) B^T`` with ``B`` the orthonormal transform basis of the grid
(:class:`~stso_jax.transforms.SpectralBasis`: Fourier modes on periodic axes, sines on
Dirichlet axes, cosines on Neumann axes) and user-given eigenvalues ``q_k > 0``. Because ``B``
is orthonormal and ``dW`` is white, ``xi = B^T dW`` is white as well (i.i.d.
``Normal(0, dt / dV)`` per coefficient), so a step draws ``xi`` directly as coefficients and
forms

    Q^{1/2} dW = B (sqrt(q) xi),                        covariance (dt / dV) Q per step.

The step is still an affine, injective map of the impulse, so the density of the uncontrolled
chain over the controlled one along a controlled path is, exactly,
``exp(-sqrt(rho) N - rho/2 P)`` with the Girsanov terms of the Cameron–Martin space of ``Q``:

    N = sum_n <Q^{-1/2} Phi_n, dW_n> dV = sum_n <q^{-1/2} B^T Phi_n, xi_n> dV,
    P = sum_n |Q^{-1/2} Phi_n|^2 dV dt  = sum_n |q^{-1/2} B^T Phi_n|^2 dV dt

(the Gaussian density of the impulse, ``Normal(0, rho^{-1} (dt / dV) Q)``, shifted by
``dt Phi_n``). With ``q = 1`` they are the white-noise terms. ``P`` is the control's
Cameron–Martin norm under ``Q``: forcing a mode that the noise hardly excites (small ``q_k``) is
expensive, since an uncontrolled path rarely looks like that.

A power law of the Laplacian's eigenvalues, ``q_k = (1 + lambda_k / lambda_1)^(-alpha)``
(:meth:`SpectralCovariance.power_law`, ``lambda_k >= 0`` those of ``-Δ_h``, ``lambda_1`` the
smallest positive one), damps short waves: ``alpha = 0`` is white noise, and on a
``d``-dimensional grid the pointwise variance stays bounded under refinement (``Q`` trace
class in the limit) for ``alpha > d / 2``.

Rollouts use :func:`noise_model`: the rollout's noise in the coordinates it steps in (the
state's, or the spectral modal coordinates, where ``sqrt(q)`` is a pointwise product and the
coloured noise costs nothing extra).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax import _checks
from stso_jax.grid import Grid, check_grid
from stso_jax.noise import cylindrical_increment
from stso_jax.transforms import SpectralBasis


class SpectralCovariance:
    """``Q = B diag(q) B^T``: a covariance diagonal in the grid's transform basis ``B``.

    Args:
        grid: the SPDE's grid.
        eigenvalues: ``q``, finite and > 0, of shape ``SpectralBasis(grid).shape`` (the
            coefficients' layout; in 1D ``(n,)`` in the order of
            :func:`~stso_jax.transforms.frequencies`). Use :meth:`power_law` for the usual
            choice, or :meth:`SpectralBasis.to_coefficient_layout
            <stso_jax.transforms.SpectralBasis.to_coefficient_layout>` to permute eigenvalues
            given per field axis.
    """

    def __init__(self, grid: Grid, eigenvalues):
        check_grid(grid, "SpectralCovariance")
        self.grid = grid
        self.basis = SpectralBasis(grid)
        q = np.asarray(eigenvalues, dtype=np.float64)
        if q.shape != self.basis.shape:
            hint = ""
            if q.shape == grid.shape:
                hint = (
                    f": the coefficients' layout is not the grid's {grid.shape}; "
                    "SpectralBasis(grid).to_coefficient_layout(eigenvalues) permutes "
                    "eigenvalues given per field axis into it"
                )
            raise ValueError(
                f"eigenvalues must have shape {self.basis.shape} (SpectralBasis(grid).shape), "
                f"got {q.shape}{hint}"
            )
        if not np.all(np.isfinite(q)):
            bad = q[~np.isfinite(q)][0]
            raise ValueError(
                f"eigenvalues must be finite and > 0 (Q positive definite), got {bad} at "
                f"{np.count_nonzero(~np.isfinite(q))} of {q.size} modes"
            )
        if not np.all(q > 0):
            raise ValueError(
                f"eigenvalues must be finite and > 0 (Q positive definite), got min {q.min():.3g}"
            )
        self.eigenvalues = q
        self.sqrt_eigenvalues = np.sqrt(q)
        self.inverse_sqrt_eigenvalues = 1.0 / np.sqrt(q)

    @classmethod
    def power_law(cls, grid: Grid, alpha: float) -> SpectralCovariance:
        """``q_k = (1 + lambda_k / lambda_1)^(-alpha)``, ``alpha >= 0`` (module docstring)."""
        return cls(grid, power_law_eigenvalues(grid, alpha))

    def matrix(self, power: float = 1.0) -> np.ndarray:
        """``Q^power`` (``B diag(q^power) B^T``; ``Q`` by default, ``Q^{1/2}`` with 0.5) as a
        dense ``(grid.size, grid.size)`` float64 matrix on flattened fields (for checks and
        the exact baselines on small grids)."""
        with jax.enable_x64(True):
            eye = jnp.eye(self.grid.size, dtype=jnp.float64).reshape(-1, *self.grid.shape)
            coefficients = self.basis.forward(eye) * jnp.asarray(self.eigenvalues**power)
            columns = np.asarray(self.basis.inverse(coefficients), dtype=np.float64)
        return columns.reshape(self.grid.size, -1).T

    def sqrt_from_coefficients(self, xi: jax.Array) -> jax.Array:
        """``B (sqrt(q) xi)``: coefficients ``(..., *basis.shape)`` -> fields ``(...,
        *grid.shape)``; ``Q^{1/2} dW`` for ``xi = B^T dW``."""
        return self.basis.inverse(jnp.asarray(self.sqrt_eigenvalues, xi.dtype) * xi)

    def inverse_sqrt_coefficients(self, field: jax.Array) -> jax.Array:
        """``q^{-1/2} B^T field``: fields -> coefficients, the coefficients of
        ``Q^{-1/2} field``."""
        return jnp.asarray(self.inverse_sqrt_eigenvalues, field.dtype) * self.basis.forward(field)


def power_law_eigenvalues(grid: Grid, alpha: float) -> np.ndarray:
    """``(1 + lambda_k / lambda_1)^(-alpha)`` per coefficient of ``SpectralBasis(grid)``,
    float64 of its shape, with ``lambda_k >= 0`` the eigenvalues of the homogeneous discrete
    ``-Δ`` on ``grid`` and ``lambda_1`` the smallest positive one (the zero mode of a periodic
    or Neumann grid gets ``q = 1``)."""
    _checks.non_negative("alpha", alpha)
    lam = -SpectralBasis(grid).laplacian_symbol()
    lam = np.where(lam < 1e-12 * lam.max(), 0.0, lam)  # round-off of the zero mode
    smallest = lam[lam > 0].min()
    return (1.0 + lam / smallest) ** (-float(alpha))


class WhiteNoise:
    """Cylindrical noise in a rollout's coordinates: ``dW`` of ``shape`` (the state's noise
    channels, or modal coefficients), kicked and weighed as it is."""

    def __init__(self, shape: tuple[int, ...]):
        self.shape = tuple(shape)

    def increment(self, key, step, dt: float, dV: float, dtype):
        """The white increment of step ``step``, ``Normal(0, dt / dV)`` of :attr:`shape`."""
        return cylindrical_increment(key, step, self.shape, dt, dV, dtype)

    def kick(self, dw: jax.Array) -> jax.Array:
        """The noise's part of the impulse (times ``rho^{1/2}``): ``dW`` itself."""
        return dw

    def cameron_martin(self, phi: jax.Array) -> jax.Array:
        """What ``Phi`` is paired with ``dW`` as in ``N`` and ``P``: ``Phi`` itself."""
        return phi


class QWienerNoise(WhiteNoise):
    """Q-Wiener noise of a :class:`SpectralCovariance` in a rollout's coordinates.

    The increment is ``xi = B^T dW`` (white coefficients, ``(C, *basis.shape)``); in state
    coordinates the kick is ``B (sqrt(q) xi)`` and ``Phi`` is paired as ``q^{-1/2} B^T Phi``;
    in the spectral modal coordinates (``modal``, the carry already being ``B^T X``) both are
    pointwise products.
    """

    def __init__(self, covariance: SpectralCovariance, n_channels: int, *, modal: bool):
        super().__init__((n_channels, *covariance.basis.shape))
        self.covariance = covariance
        self.modal = modal

    def kick(self, dw):
        if self.modal:
            return jnp.asarray(self.covariance.sqrt_eigenvalues, dw.dtype) * dw
        return self.covariance.sqrt_from_coefficients(dw)

    def cameron_martin(self, phi):
        if self.modal:
            return jnp.asarray(self.covariance.inverse_sqrt_eigenvalues, phi.dtype) * phi
        return self.covariance.inverse_sqrt_coefficients(phi)


def noise_model(spde, shape: tuple[int, ...], *, modal: bool) -> WhiteNoise:
    """The noise of ``spde`` in a rollout's coordinates of noise shape ``shape``: white unless
    ``spde.noise_covariance`` is set (then ``modal`` says whether the coordinates are the
    covariance's own spectral coefficients)."""
    covariance = getattr(spde, "noise_covariance", None)
    if covariance is None:
        return WhiteNoise(shape)
    return QWienerNoise(covariance, shape[0], modal=modal)
