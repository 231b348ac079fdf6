"""Random initial conditions whose law is known exactly.

A random initial state ``X_0 = initial(key)`` of an SPDE (``HeatEquation(initial=...)``) can be
any function of a key; one that also states its mean and covariance (:meth:`moments`) can be
used by the exact baselines (:mod:`stso_jax.baselines`), which treat ``X_0`` through its first
two moments.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


class RandomSineField:
    """``key -> h_0 = (A / K) sum_{k,l <= K} c_kl sin(k pi x / a) sin(l pi y / a)``,
    ``c_kl ~ N(0, 1)`` i.i.d.: a smooth field of shape ``grid.shape`` (2D) that vanishes on a
    Dirichlet boundary, pointwise standard deviation about ``A / 2`` for ``K = 3``.

    The field is a linear map of the ``K^2`` standard normals, ``vec(h_0) = L vec(c)`` with
    ``L = (A / K) kron(S_x, S_y)`` (row-major ``vec``, ``S`` the sampled sines per axis), so its
    law is Gaussian with mean 0 and covariance ``L L^T`` (:meth:`moments`).

    Args:
        grid: a 2D grid.
        amplitude: ``A >= 0``.
        modes: ``K >= 1`` sine modes per axis.
    """

    def __init__(self, grid, amplitude: float, modes: int):
        if grid.ndim != 2:
            raise ValueError(f"RandomSineField needs a 2D grid, got {grid.ndim} axes")
        k = np.arange(1, modes + 1)
        self.grid_shape = tuple(grid.shape)
        self.amplitude, self.modes = amplitude, modes
        self.basis = [
            np.sin(np.pi * np.outer(axis, k) / length)
            for axis, length in zip(grid.axes, grid.lengths)
        ]  # (n_axis, K) per axis

    def __call__(self, key: jax.Array) -> jax.Array:
        c = jax.random.normal(key, (self.modes, self.modes))
        bx, by = (jnp.asarray(b, c.dtype) for b in self.basis)
        return (self.amplitude / self.modes) * bx @ c @ by.T

    def moments(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean ``(nx, ny)`` and covariance ``(nx ny, nx ny)`` of ``h_0`` (float64, exact)."""
        linear = (self.amplitude / self.modes) * np.kron(*self.basis)
        return np.zeros(self.grid_shape), linear @ linear.T
