"""Initial conditions: random fields whose law is known exactly, and banks of states (an SPDE
checks its ``initial`` argument with :func:`~stso_jax.spde.base.parse_initial`, and the default
:meth:`~stso_jax.spde.base.AbstractSPDE.initial_state` turns it into ``X_0``).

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


class UniformMixture:
    """``key -> h_0 = m + s z``, ``z ~ N(0, I)`` of ``grid.shape``: a uniform state ``m`` with
    independent perturbations of standard deviation ``s`` per node (a quenched mixture, the
    usual start of spinodal decomposition). Gaussian with mean ``m`` and covariance ``s^2 I``
    (:meth:`moments`).

    Args:
        grid: any grid.
        mean: ``m`` (finite).
        std: ``s >= 0``.
    """

    def __init__(self, grid, mean: float, std: float):
        if not np.isfinite(mean) or not np.isfinite(std) or std < 0:
            raise ValueError(f"mean must be finite and std >= 0, got mean={mean!r}, std={std!r}")
        self.grid_shape = tuple(grid.shape)
        self.mean, self.std = float(mean), float(std)

    def __call__(self, key: jax.Array) -> jax.Array:
        z = jax.random.normal(key, self.grid_shape)
        return self.mean + self.std * z

    def moments(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean ``grid.shape`` and covariance ``(N, N)`` of ``h_0`` (float64, exact)."""
        size = int(np.prod(self.grid_shape))
        return np.full(self.grid_shape, self.mean), self.std**2 * np.eye(size)


class StateBank:
    """``key -> states[k]`` with ``k`` uniform over the bank: an initial condition drawn from a
    fixed set of states (e.g. snapshots of an attractor).

    Args:
        states: ``(M, *field_shape)`` float array, ``M >= 1``.
    """

    def __init__(self, states):
        states = np.asarray(states, dtype=np.float64)
        if states.ndim < 2 or states.shape[0] < 1 or not np.all(np.isfinite(states)):
            raise ValueError(
                f"states must be a finite (M, *field_shape) array with M >= 1, got shape "
                f"{states.shape}"
            )
        self.states = states

    def __call__(self, key: jax.Array) -> jax.Array:
        index = jax.random.randint(key, (), 0, self.states.shape[0])
        return jnp.asarray(self.states, dtype=jnp.zeros(()).dtype)[index]
