"""Exponential time differencing: the functions ``e^{hA}``, ``phi_1(hA)``, ``phi_2(hA)`` of an
SPDE's linear part, precomputed in float64, for the ``"etd1"`` and ``"etdrk2"`` schemes of
:mod:`stso_jax.spde.base`.

``phi_1(z) = (e^z - 1) / z`` and ``phi_2(z) = (e^z - 1 - z) / z^2`` (both 1 / k! at ``z = 0``
for ``k = 1, 2``): ``h phi_1(hA) f`` is the exact contribution over one step of a constant
forcing ``f``, ``h phi_2(hA) g`` that of a forcing growing linearly by ``g`` over the step
(Cox & Matthews 2002; Hochbruck & Ostermann 2010). Two propagators:

* :class:`SpectralPropagator` — ``A`` diagonal in the grid's transform basis
  (:func:`~stso_jax.solvers.diagonal_symbol`): the functions are pointwise in coefficient
  space, one transform each way per vector (FFTs, ``O(N log N)``, on long axes; see
  :class:`~stso_jax.transforms.SpectralBasis`); the scalar ``phi_k`` are evaluated by their
  Taylor series near 0, where the closed forms cancel.
* :class:`DensePropagator` — any ``A``: the three ``N x N`` matrices, read off one matrix
  exponential of the block matrix ``[[hA, I, 0], [0, 0, I], [0, 0, 0]]`` (its first block row
  is ``[e^{hA}, phi_1(hA), phi_2(hA)]``), ``2 N^2`` flops per application; for small states.

Both expose the same three steps: ``to_basis`` (a state to the coordinates where the functions
act), ``apply(name, c)`` and ``from_basis``, so a scheme transforms each vector once.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from stso_jax.solvers import channel_symbol, state_matrix
from stso_jax.transforms import SpectralBasis

FUNCTIONS = ("exp", "phi1", "phi2")

# the dense propagator's matrix exponential is of a 3N x 3N matrix
DENSE_MAX_SIZE = 2048


def phi_functions(z: np.ndarray) -> dict[str, np.ndarray]:
    """``{"exp": e^z, "phi1": phi_1(z), "phi2": phi_2(z)}`` of a real float64 array ``z``.

    The closed forms for ``|z| >= 0.1``, the Taylor series ``sum_k z^k / (k + j)!`` (12 terms,
    truncation below 1e-22) for ``|z| < 0.1``, where ``e^z - 1 - z`` loses digits to
    cancellation.
    """
    z = np.asarray(z, dtype=np.float64)
    small = np.abs(z) < 0.1
    safe = np.where(small, 1.0, z)
    series = [np.zeros_like(z), np.zeros_like(z)]
    for k in range(12):
        series[0] += z**k / math.factorial(k + 1)
        series[1] += z**k / math.factorial(k + 2)
    phi1 = np.where(small, series[0], np.expm1(safe) / safe)
    phi2 = np.where(small, series[1], (np.expm1(safe) - safe) / safe**2)
    return {"exp": np.exp(z), "phi1": phi1, "phi2": phi2}


class SpectralPropagator:
    """``e^{hA}``, ``phi_1(hA)``, ``phi_2(hA)`` for ``A = Q diag(lambda) Q^T``.

    Args:
        basis: the grid's transform basis ``Q``.
        symbol: ``lambda``, float of ``basis.shape`` (real), or ``(C, *basis.shape)`` for
            ``C`` channels each on its own.
        dt: the step ``h`` (> 0).
    """

    def __init__(self, basis: SpectralBasis, symbol: np.ndarray, dt: float):
        symbol = channel_symbol(symbol, basis)
        self.basis = basis
        self.coefficients = phi_functions(dt * symbol)

    def to_basis(self, x: jax.Array) -> jax.Array:
        """``Q^T x`` of one state ``(C, *grid.shape)``."""
        return self.basis.forward(x)

    def from_basis(self, c: jax.Array) -> jax.Array:
        """``Q c``."""
        return self.basis.inverse(c)

    def apply(self, name: str, c: jax.Array) -> jax.Array:
        """``f(h lambda) * c`` for ``f`` = ``name`` in :data:`FUNCTIONS`."""
        return jnp.asarray(self.coefficients[name], c.dtype) * c


class DensePropagator:
    """``e^{hA}``, ``phi_1(hA)``, ``phi_2(hA)`` as dense float64 matrices of a linear operator
    on states of ``state_shape``.

    Args:
        matrix: ``(N, N)``, the operator ``A`` on the flattened state (N <= 2048).
        dt: the step ``h`` (> 0).
        state_shape: shape of one state, ``prod(state_shape) == N``.
    """

    def __init__(self, matrix: np.ndarray, dt: float, state_shape: tuple[int, ...]):
        matrix, n = state_matrix(matrix, state_shape)
        if n > DENSE_MAX_SIZE:
            raise ValueError(
                f"the dense exponential propagator takes states of at most {DENSE_MAX_SIZE} "
                f"values, got {n}; an exponential scheme on a larger grid needs a linear part "
                "that is diagonal in the grid's transform basis (stso_jax.solvers."
                "diagonal_symbol)"
            )
        block = np.zeros((3 * n, 3 * n))
        block[:n, :n] = dt * matrix
        block[:n, n : 2 * n] = np.eye(n)
        block[n : 2 * n, 2 * n :] = np.eye(n)
        top = scipy.linalg.expm(block)[:n]
        self.state_shape = tuple(state_shape)
        self.matrices = {name: top[:, i * n : (i + 1) * n] for i, name in enumerate(FUNCTIONS)}

    def to_basis(self, x: jax.Array) -> jax.Array:
        return x.reshape(-1)

    def from_basis(self, c: jax.Array) -> jax.Array:
        return c.reshape(self.state_shape)

    def apply(self, name: str, c: jax.Array) -> jax.Array:
        return jnp.asarray(self.matrices[name], c.dtype) @ c
