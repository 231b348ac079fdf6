"""Finite-difference operators on a :class:`~stso_jax.grid.Grid`, as pure stencil functions.

Every operator takes one field ``u`` of shape ``grid.shape`` (no batch axis; ``jax.vmap`` for
batches) and returns a field of the same shape. Boundary values enter through one ghost layer:

* Dirichlet, value ``g``: the ghost node *is* the boundary vertex, ``u_ghost = g``.
* Neumann, outward normal derivative ``q`` on the cell face: ``u_ghost = u_edge + q dx``
  (``q = 0`` is the mirror, a zero-flux wall).
* Periodic: the ghost is the node on the opposite side; ``values`` must be 0 on that axis.

Each axis uses its own boundary condition (``grid.boundaries``). ``values`` is a scalar (all
sides), a ``(low, high)`` pair (1D), or one pair per axis. Operators are affine in ``u``:
``op(u) = op(u, values=0) + op(0, values)``; the first part is linear, which is what the
implicit solvers factorise (:func:`dense_matrix`). The fourth-order operators take no values:
they are the homogeneous squares of the second difference (:func:`fourth_derivative`).

Orders of accuracy (smooth ``u``, spacing ``h``): the central first and the second difference
are second order, ``u_x + h^2 u_xxx / 6`` and ``u_xx + h^2 u_xxxx / 12``; the fourth difference
is second order, ``u_xxxx + h^2 u_xxxxxx / 6``; on a periodic axis a Fourier mode
``e^{i k x}`` is an exact eigenfunction of each, with eigenvalues ``i sin(k h) / h``,
``-(4 / h^2) sin^2(k h / 2)`` and ``(16 / h^4) sin^4(k h / 2)``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax.grid import Grid

BoundaryValues = float | tuple[float, float] | tuple[tuple[float, float], ...]


def boundary_pairs(grid: Grid, values: BoundaryValues = 0.0) -> tuple[tuple[float, float], ...]:
    """Normalise ``values`` to one ``(low, high)`` pair per axis of ``grid``."""
    if np.ndim(values) == 0:
        pairs = ((float(values), float(values)),) * grid.ndim
    elif grid.ndim == 1 and np.shape(values) == (2,):
        pairs = ((float(values[0]), float(values[1])),)
    elif np.shape(values) == (grid.ndim, 2):
        pairs = tuple((float(lo), float(hi)) for lo, hi in values)
    else:
        raise ValueError(
            f"boundary values must be a scalar, a (low, high) pair in 1D, or {grid.ndim} pairs; "
            f"got {values!r}"
        )
    for axis, periodic in enumerate(grid.periodic):
        if periodic and any(v != 0.0 for v in pairs[axis]):
            raise ValueError(
                f"boundary values must be 0 on a periodic axis (axis {axis}), got {values!r}"
            )
    return pairs


def pad(u: jax.Array, grid: Grid, axis: int, values: BoundaryValues = 0.0) -> jax.Array:
    """``u`` with one ghost node on each side of ``axis``; shape grows by 2 along ``axis``."""
    _check_field(u, grid)
    low, high = boundary_pairs(grid, values)[axis]
    first = jax.lax.index_in_dim(u, 0, axis, keepdims=True)
    last = jax.lax.index_in_dim(u, u.shape[axis] - 1, axis, keepdims=True)
    h = grid.spacing[axis]
    kind = grid.boundaries[axis]
    if kind == "dirichlet":
        ghost_low = jnp.full_like(first, low)
        ghost_high = jnp.full_like(last, high)
    elif kind == "neumann":
        ghost_low = first + low * h
        ghost_high = last + high * h
    else:
        ghost_low, ghost_high = last, first
    return jnp.concatenate([ghost_low, u, ghost_high], axis=axis)


def second_derivative(
    u: jax.Array, grid: Grid, axis: int = 0, values: BoundaryValues = 0.0
) -> jax.Array:
    """Central second difference ``(u_{j+1} - 2 u_j + u_{j-1}) / h^2`` along ``axis``."""
    p = pad(u, grid, axis, values)
    n = u.shape[axis]
    left = jax.lax.slice_in_dim(p, 0, n, axis=axis)
    right = jax.lax.slice_in_dim(p, 2, n + 2, axis=axis)
    return (left - 2.0 * u + right) / grid.spacing[axis] ** 2


def laplacian(u: jax.Array, grid: Grid, values: BoundaryValues = 0.0) -> jax.Array:
    """Standard (3-point in 1D, 5-point in 2D, 7-point in 3D) Laplacian, second order in the
    spacing."""
    return sum(second_derivative(u, grid, axis, values) for axis in range(grid.ndim))


def laplacian_boundary_term(
    grid: Grid, values: BoundaryValues, coefficient: float | np.ndarray = 1.0
) -> np.ndarray:
    """``coefficient * laplacian(0, values)``: the affine part of the Laplacian, what boundary
    values add to ``coefficient * Δu`` (nonzero only next to a wall with a nonzero value).

    A NumPy array of ``grid.shape`` in JAX's default float dtype, computed as one compiled
    program (op by op, a fresh process compiles each primitive of the stencil on its own) and
    kept for the next problem built on the same grid.
    """
    dtype = np.dtype(jax.dtypes.canonicalize_dtype(np.float64))
    pairs = boundary_pairs(grid, values)
    if np.ndim(coefficient) == 0:
        return _kept_boundary_term(grid, pairs, float(coefficient), dtype).copy()
    return _boundary_term(grid, pairs, coefficient, dtype)  # a coefficient field: not kept


def _boundary_term(grid: Grid, pairs, coefficient, dtype) -> np.ndarray:
    zeros = np.zeros(grid.shape, dtype)
    return np.asarray(jax.jit(lambda z: coefficient * laplacian(z, grid, pairs))(zeros))


_kept_boundary_term = functools.lru_cache(maxsize=32)(_boundary_term)


def derivative(
    u: jax.Array,
    grid: Grid,
    axis: int = 0,
    values: BoundaryValues = 0.0,
    scheme: str = "central",
) -> jax.Array:
    """First derivative along ``axis``.

    ``scheme``: ``"central"`` ``(u_{j+1} - u_{j-1}) / 2h`` (second order), ``"backward"``
    ``(u_j - u_{j-1}) / h`` or ``"forward"`` ``(u_{j+1} - u_j) / h`` (first order, for upwinding).
    """
    if scheme not in ("central", "backward", "forward"):
        raise ValueError(f"scheme must be 'central', 'backward' or 'forward', got {scheme!r}")
    p = pad(u, grid, axis, values)
    n = u.shape[axis]
    left = jax.lax.slice_in_dim(p, 0, n, axis=axis)
    right = jax.lax.slice_in_dim(p, 2, n + 2, axis=axis)
    h = grid.spacing[axis]
    if scheme == "central":
        return (right - left) / (2.0 * h)
    if scheme == "backward":
        return (u - left) / h
    return (right - u) / h


def fourth_derivative(u: jax.Array, grid: Grid, axis: int = 0) -> jax.Array:
    """``u_xxxx`` along ``axis``: the homogeneous second difference applied twice.

    The ghost layers of both applications are those of ``values = 0``, which fixes two
    conditions per end: periodic, the 5-point stencil
    ``(u_{j-2} - 4 u_{j-1} + 6 u_j - 4 u_{j+1} + u_{j+2}) / h^4`` all round; Dirichlet,
    ``u = 0`` and ``u_xx = 0`` (simple support); Neumann, ``u_x = 0`` and ``u_xxx = 0`` (zero
    slope and zero flux of ``u_xx``, the walls of a Cahn–Hilliard fluid). Its matrix is the
    square of :func:`second_difference_matrix`, so it is diagonal in the same basis (Fourier,
    sine or cosine modes; :mod:`stso_jax.transforms`). Second order in the spacing.
    """
    return second_derivative(second_derivative(u, grid, axis), grid, axis)


def biharmonic(u: jax.Array, grid: Grid) -> jax.Array:
    """``Δ² u``: the homogeneous :func:`laplacian` applied twice (the conditions of
    :func:`fourth_derivative` on every wall). On a Dirichlet grid it is
    :func:`biharmonic_simply_supported`. Second order in the spacing."""
    return laplacian(laplacian(u, grid), grid)


def biharmonic_simply_supported(u: jax.Array, grid: Grid) -> jax.Array:
    """``u_xxxx`` for a simply supported beam or plate: ``u = 0`` and ``u_xx = 0`` on the boundary.

    With both conditions the ghost values are odd reflections, so the operator is the square of
    the homogeneous Dirichlet Laplacian; its eigenvalues are ``lambda_k^2`` with
    ``lambda_k = (4 / dx^2) sin^2(k pi / (2 (n + 1)))`` -> ``(k pi / a)^4``. Needs a Dirichlet grid.
    """
    if grid.boundary != "dirichlet":
        raise ValueError(
            f"biharmonic_simply_supported needs a grid with boundary='dirichlet', "
            f"got {grid.boundary!r}"
        )
    return laplacian(laplacian(u, grid), grid)


def dense_matrix(linear_fn, in_shape: tuple[int, ...]) -> np.ndarray:
    """Matrix of a *linear* map on arrays of ``in_shape``, built from its action on unit vectors.

    Returns a float64 ``(out_size, in_size)`` array with ``fn(u).ravel() == M @ u.ravel()``.
    Evaluated in float64 as one compiled program (op by op, a fresh process compiled each
    primitive of the stencil on its own: half a second for heat1d's), also when called while
    a function is traced (a rollout under ``jit`` that binds a traced coefficient builds its
    solve there).
    """
    size = int(np.prod(in_shape))
    with jax.enable_x64(True), jax.ensure_compile_time_eval():
        basis = np.eye(size, dtype=np.float64).reshape(size, *in_shape)
        columns = jax.jit(jax.vmap(linear_fn))(basis)
        columns = np.asarray(columns, dtype=np.float64).reshape(size, -1)
    return columns.T


def _check_field(u: jax.Array, grid: Grid) -> None:
    if tuple(u.shape) != grid.shape:
        raise ValueError(
            f"field must have the grid's shape {grid.shape}, got {tuple(u.shape)}; "
            "operators act on one field: for a state of shape (channels, *grid) pass one "
            "channel, x[0], and put the channel axis back with [None]; use jax.vmap for "
            "batches"
        )


def axis_grid(grid: Grid, axis: int) -> Grid:
    """The 1D grid along ``axis`` of ``grid`` (same node count, length and boundary)."""
    return Grid((grid.shape[axis],), (grid.lengths[axis],), grid.boundaries[axis])


def second_difference_matrix(grid: Grid, axis: int = 0) -> np.ndarray:
    """Matrix of the homogeneous second difference along ``axis``, ``(n_axis, n_axis)`` float64.

    Symmetric for every boundary type; the 1D factor of a separable Laplacian.
    """
    return _second_difference_matrix(axis_grid(grid, axis)).copy()


@functools.lru_cache(maxsize=32)
def _second_difference_matrix(line: Grid) -> np.ndarray:
    # kept per line grid: a fresh compile per call (dense_matrix jits its function) would cost
    # each problem built on the same grid a tenth of a second
    return dense_matrix(lambda u: second_derivative(u, line), line.shape)
