"""Orthonormal real transforms that diagonalise the second difference on each kind of axis.

On every axis of a :class:`~stso_jax.grid.Grid` the homogeneous second difference
(:func:`~stso_jax.operators.second_derivative` with ``values = 0``) is a symmetric matrix whose
eigenvectors are a classical orthonormal basis, applied in ``O(n log n)`` by an FFT:

* Dirichlet (nodes ``x_j = j h``, ``j = 1..n``, ``h = L / (n + 1)``): the type-I sine transform,
  ``c_k = sqrt(2 / (n + 1)) sum_j x_j sin(pi k j / (n + 1))``, ``k = 1..n``, stored at index
  ``k - 1``; eigenvalue ``-(4 / h^2) sin^2(pi k / (2 (n + 1)))``. Its own inverse.
* Neumann (cell centres ``x_j = (j + 1/2) h``, ``h = L / n``, mirror ghosts): the type-II
  cosine transform, ``c_k = w_k sum_j x_j cos(pi k (2 j + 1) / (2 n))``, ``k = 0..n-1``,
  ``w_0 = sqrt(1 / n)``, ``w_k = sqrt(2 / n)``; eigenvalue ``-(4 / h^2) sin^2(pi k / (2 n))``.
  Its inverse is the type-III transform.
* Periodic (``x_j = j h``, ``h = L / n``): the real Fourier basis, packed as ``n`` real
  coefficients (:func:`rdft`): index ``p <= n // 2`` holds the cosine of frequency ``p``, index
  ``p > n // 2`` the sine of frequency ``p - n // 2``; eigenvalue ``-(4 / h^2) sin^2(pi f / n)``
  for frequency ``f``. A real basis (rather than complex exponentials) keeps white noise white
  and inner products unchanged coefficient by coefficient, which modal rollouts rely on; it
  diagonalises every operator that is a real, symmetric circulant along the axis (even-order
  differences), not odd ones such as advection.

Each transform is written here on top of ``jnp.fft.rfft`` / ``irfft`` (a zero-padded real FFT
of length ``2 (n + 1)`` for the sine transform, ``2 n`` for the cosine transform, ``n`` for
the Fourier basis), so it runs on every JAX backend and is differentiable in both modes. All
act along one axis of an array of any shape and keep its dtype (float32 -> float32).

:class:`SpectralBasis` applies them axis by axis, each either by its FFT or by a product with
its ``n x n`` matrix (:func:`transform_matrix`): on XLA:CPU a matrix product (a GEMM) is faster
than the FFT on short axes (:data:`FFT_MIN_LENGTH`), and an FFT whose length has a large
prime factor (``2 (n + 1) = 514`` for ``n = 256``) runs several times slower than one of a
smooth length.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax.grid import Grid


def _along(fn, x: jax.Array, axis: int) -> jax.Array:
    """``fn`` (acting on the last axis) applied along ``axis`` of ``x``."""
    if axis in (-1, x.ndim - 1):
        return fn(x)
    return jnp.moveaxis(fn(jnp.moveaxis(x, axis, -1)), -1, axis)


def _dst1(x):
    n = x.shape[-1]
    padded = jnp.concatenate(
        [jnp.zeros(x.shape[:-1] + (1,), x.dtype), x, jnp.zeros(x.shape[:-1] + (n + 1,), x.dtype)],
        axis=-1,
    )
    spectrum = jnp.fft.rfft(padded, axis=-1)[..., 1 : n + 1]
    return (-math.sqrt(2.0 / (n + 1)) * spectrum.imag).astype(x.dtype)


def dst1(x: jax.Array, axis: int = -1) -> jax.Array:
    """Orthonormal type-I sine transform along ``axis`` (its own inverse; module docstring)."""
    return _along(_dst1, x, axis)


def _dct_weights(n: int) -> np.ndarray:
    weights = np.full(n, math.sqrt(2.0 / n))
    weights[0] = math.sqrt(1.0 / n)
    return weights


def _dct2(x):
    n = x.shape[-1]
    padded = jnp.concatenate([x, jnp.zeros_like(x)], axis=-1)
    spectrum = jnp.fft.rfft(padded, axis=-1)[..., :n]
    k = np.arange(n)
    shift = np.exp(-1j * np.pi * k / (2 * n)) * _dct_weights(n)
    return (spectrum * jnp.asarray(shift, spectrum.dtype)).real.astype(x.dtype)


def _idct2(c):
    n = c.shape[-1]
    k = np.arange(n)
    # x_j = Re sum_k w_k c_k e^{i pi k / 2n} e^{2 pi i k j / 2n}: a half spectrum of length 2n
    # with the k = 0 entry doubled (irfft counts it once, the others twice)
    shift = n * np.exp(1j * np.pi * k / (2 * n)) * _dct_weights(n)
    shift[0] *= 2.0
    complex_dtype = jnp.result_type(c.dtype, jnp.complex64)
    half = c.astype(complex_dtype) * jnp.asarray(shift, complex_dtype)
    half = jnp.concatenate([half, jnp.zeros(c.shape[:-1] + (1,), complex_dtype)], axis=-1)
    return jnp.fft.irfft(half, n=2 * n, axis=-1)[..., :n].astype(c.dtype)


def dct2(x: jax.Array, axis: int = -1) -> jax.Array:
    """Orthonormal type-II cosine transform along ``axis`` (module docstring)."""
    return _along(_dct2, x, axis)


def idct2(c: jax.Array, axis: int = -1) -> jax.Array:
    """Inverse (and transpose) of :func:`dct2`: the orthonormal type-III cosine transform."""
    return _along(_idct2, c, axis)


def _rdft(x):
    n = x.shape[-1]
    m = (n - 1) // 2  # frequencies with both a cosine and a sine
    spectrum = jnp.fft.rfft(x, axis=-1) / math.sqrt(n)
    root2 = math.sqrt(2.0)
    parts = [spectrum[..., :1].real, root2 * spectrum[..., 1 : m + 1].real]
    if n % 2 == 0:
        parts.append(spectrum[..., n // 2 :].real)
    parts.append(root2 * spectrum[..., 1 : m + 1].imag)
    return jnp.concatenate(parts, axis=-1).astype(x.dtype)


def _irdft(c):
    n = c.shape[-1]
    even = n % 2 == 0
    complex_dtype = jnp.result_type(c.dtype, jnp.complex64)
    cosine = c[..., : n // 2 + 1].astype(complex_dtype)
    sine = c[..., n // 2 + 1 :].astype(complex_dtype)  # frequencies 1..m
    zero = jnp.zeros(c.shape[:-1] + (1,), complex_dtype)
    imag = jnp.concatenate([zero, sine] + ([zero] if even else []), axis=-1)
    scale = np.full(n // 2 + 1, 1 / math.sqrt(2.0))
    scale[0] = 1.0
    if even:
        scale[-1] = 1.0
    half = (cosine + 1j * imag) * jnp.asarray(scale * math.sqrt(n), complex_dtype)
    return jnp.fft.irfft(half, n=n, axis=-1).astype(c.dtype)


def rdft(x: jax.Array, axis: int = -1) -> jax.Array:
    """Orthonormal real Fourier transform along ``axis``, packed as ``n`` real coefficients:
    ``c_0 = X_0``, ``c_p = sqrt(2) Re X_p`` (``1 <= p < n / 2``), ``c_{n/2} = X_{n/2}`` (even
    ``n``), ``c_{n//2 + f} = sqrt(2) Im X_f`` (``1 <= f < n / 2``), with
    ``X = rfft(x) / sqrt(n)``."""
    return _along(_rdft, x, axis)


def irdft(c: jax.Array, axis: int = -1) -> jax.Array:
    """Inverse (and transpose) of :func:`rdft`."""
    return _along(_irdft, c, axis)


def frequencies(n: int, boundary: str) -> np.ndarray:
    """The wavenumber index of each coefficient of an axis of ``n`` nodes, ``(n,)`` int: ``k``
    of ``sin(pi k j / (n + 1))`` (Dirichlet), of ``cos(pi k (j + 1/2) / n)`` (Neumann), or the
    frequency ``f`` of ``cos / sin(2 pi f j / n)`` (periodic)."""
    index = np.arange(n)
    if boundary == "dirichlet":
        return index + 1
    if boundary == "neumann":
        return index
    return np.where(index <= n // 2, index, index - n // 2)


def second_difference_symbol(n: int, spacing: float, boundary: str) -> np.ndarray:
    """Eigenvalues of the homogeneous 1D second difference in the order of the axis's
    transform, ``(n,)`` float64 (all <= 0; module docstring)."""
    k = frequencies(n, boundary)
    if boundary == "dirichlet":
        angle = np.pi * k / (2 * (n + 1))
    elif boundary == "neumann":
        angle = np.pi * k / (2 * n)
    else:
        angle = np.pi * k / n
    return -(4.0 / spacing**2) * np.sin(angle) ** 2


# each boundary kind's transform and its inverse, by FFT
FORWARD = {"dirichlet": dst1, "neumann": dct2, "periodic": rdft}
INVERSE = {"dirichlet": dst1, "neumann": idct2, "periodic": irdft}

METHODS = ("auto", "fft", "matrix")
# Shortest axis on which method="auto" applies a transform by its FFT rather than by its
# n x n matrix. Measured on the 2-core x86_64 CPU (XLA:CPU, float32; the sine transform,
# forward, FFT against matrix; benchmarks/bench_transforms.py, docs/benchmarks.md): on 100
# rows 0.16 / 0.12 ms at n = 128, 0.53 / 0.28 at 256 (an FFT of length 2 * 257), 0.50 / 0.74
# at 512, 7.6 / 74 at 4096; on 3200 rows (a 2D field's) 2.4 / 1.4 at 128, 11.8 / 4.9 at 256,
# 14.9 / 31.4 at 512.
FFT_MIN_LENGTH = 512


def transform_matrix(n: int, boundary: str) -> np.ndarray:
    """The ``(n, n)`` float64 matrix ``M`` of an axis's transform, from the closed forms of the
    module docstring: ``forward(x) = x @ M`` along the last axis (``M[j, p]`` is coefficient
    ``p`` of the unit vector ``e_j``); ``M`` is orthogonal, so the inverse is ``c @ M.T``."""
    j = np.arange(n)[:, None]
    k = frequencies(n, boundary)[None, :]
    if boundary == "dirichlet":
        return math.sqrt(2.0 / (n + 1)) * np.sin(np.pi * (j + 1) * k / (n + 1))
    if boundary == "neumann":
        return _dct_weights(n) * np.cos(np.pi * k * (2 * j + 1) / (2 * n))
    p = np.arange(n)[None, :]
    scale = np.where((k == 0) | (2 * k == n), 1.0, math.sqrt(2.0)) / math.sqrt(n)
    angle = 2 * np.pi * k * j / n
    return scale * np.where(p <= n // 2, np.cos(angle), -np.sin(angle))


def minor_axis_plan(n_axes: int) -> tuple[list[tuple[int | None, int]], tuple[int, ...]]:
    """How a change of basis per axis keeps every product on the minor axis: the axes last to
    first, each swapped into the minor position if not there. Returns the plan, one
    ``(position swapped with the minor one or None, field axis)`` per axis, and the order of
    the field axes it leaves (``order[p]``: the field axis at position ``p``)."""
    order = list(range(n_axes))
    plan = []
    for k in reversed(range(n_axes)):
        position = order.index(k)
        swapped = None if position == n_axes - 1 else position
        if swapped is not None:
            order[position], order[-1] = order[-1], order[position]
        plan.append((swapped, k))
    return plan, tuple(order)


class SpectralBasis:
    """The tensor product of the per-axis transforms of ``grid`` (module docstring): an
    orthonormal basis ``Q`` of fields in which every Kronecker sum of per-axis second
    differences, and every polynomial in them, is diagonal.

    :meth:`forward` computes ``c = Q^T x`` and :meth:`inverse` ``x = Q c``, both on the last
    ``grid.ndim`` axes of arrays ``(..., *grid.shape)`` (any leading axes). Every axis is
    transformed on the minor (last) position: the axes are taken last to first, each swapped
    into the minor position in turn, so the coefficients come out with their axes in the
    order :attr:`axis_order` (``(1, 0)`` in 2D, as in
    :class:`~stso_jax.solvers.SeparableImplicitSolver`) and shape :attr:`shape`.

    Args:
        grid: the grid.
        method: how an axis is transformed: ``"fft"`` (``O(n log n)``, the functions of this
            module), ``"matrix"`` (a product with :func:`transform_matrix`, ``O(n^2)`` but a
            GEMM), or ``"auto"``, the FFT on axes of at least :data:`FFT_MIN_LENGTH` nodes.
    """

    def __init__(self, grid: Grid, method: str = "auto"):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        self.grid = grid
        self.method = method
        self.axis_methods = tuple(
            "fft" if method == "fft" or (method == "auto" and n >= FFT_MIN_LENGTH) else "matrix"
            for n in grid.shape
        )
        self.matrices = {
            axis: transform_matrix(n, kind)
            for axis, (n, kind, how) in enumerate(
                zip(grid.shape, grid.boundaries, self.axis_methods)
            )
            if how == "matrix"
        }
        self._plan, self.axis_order = minor_axis_plan(grid.ndim)

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of the coefficients of one field: ``grid.shape`` in :attr:`axis_order`."""
        return tuple(self.grid.shape[k] for k in self.axis_order)

    def _transform(self, x, k, inverse):
        if self.axis_methods[k] == "matrix":
            matrix = self.matrices[k].T if inverse else self.matrices[k]
            return x @ jnp.asarray(matrix, dtype=x.dtype)
        table = INVERSE if inverse else FORWARD
        return table[self.grid.boundaries[k]](x, -1)

    def forward(self, x: jax.Array) -> jax.Array:
        """``c = Q^T x``: ``(..., *grid.shape)`` -> ``(..., *shape)``."""
        n_axes = self.grid.ndim
        for swapped, k in self._plan:
            if swapped is not None:
                x = jnp.swapaxes(x, swapped - n_axes, -1)
            x = self._transform(x, k, inverse=False)
        return x

    def inverse(self, c: jax.Array) -> jax.Array:
        """``x = Q c``, the inverse (and transpose) of :meth:`forward`."""
        n_axes = self.grid.ndim
        for swapped, k in reversed(self._plan):
            c = self._transform(c, k, inverse=True)
            if swapped is not None:
                c = jnp.swapaxes(c, swapped - n_axes, -1)
        return c

    def to_coefficient_layout(self, field_array: np.ndarray) -> np.ndarray:
        """A per-mode array given in the field's axis order (e.g. eigenvalues indexed
        ``[k_x, k_y]``) permuted to the coefficients' order :attr:`axis_order`."""
        return np.transpose(np.asarray(field_array), self.axis_order)

    def laplacian_symbol(self) -> np.ndarray:
        """Eigenvalues of the homogeneous :func:`~stso_jax.operators.laplacian` in the
        coefficients' layout (float64 of :attr:`shape`): the sum over axes of
        :func:`second_difference_symbol`."""
        total = np.zeros(self.grid.shape)
        for axis, (n, h, kind) in enumerate(
            zip(self.grid.shape, self.grid.spacing, self.grid.boundaries)
        ):
            shape = [1] * self.grid.ndim
            shape[axis] = n
            total = total + second_difference_symbol(n, h, kind).reshape(shape)
        return self.to_coefficient_layout(total)
