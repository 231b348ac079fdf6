"""Implicit solves ``x = (I - dt A)^{-1} rhs`` for the linear part of a semi-implicit step.

A solver is built once, outside ``jit``, from the linear operator; calling it is a pure function
of ``rhs`` (one state, shape ``state_shape``). The factorisations are computed in float64 and
cast to the dtype of ``rhs`` when applied.

Three solvers, by what ``A`` allows:

* :class:`DenseImplicitSolver` — any ``A``: a precomputed inverse, ``2 N^2`` flops per step.
* :class:`SeparableImplicitSolver` — a Kronecker sum of symmetric 1D matrices: an eigen-solve
  per axis, ``4 N^{3/2}`` flops per step on a square grid.
* :class:`SpectralImplicitSolver` — ``A`` diagonal in the grid's transform basis
  (:class:`~stso_jax.transforms.SpectralBasis`: Fourier on periodic axes, sine on Dirichlet
  axes, cosine on Neumann axes), e.g. any polynomial in the Laplacian with constant
  coefficients: ``O(N log N)`` per step where the axes are long enough for their FFTs, the
  separable solve's GEMMs on shorter ones. :func:`diagonal_symbol` finds out numerically
  whether an ``A`` is such an operator and reads off its eigenvalues.

Which one an SPDE uses by default is decided by :func:`use_spectral` (measured crossovers).
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax.grid import Grid
from stso_jax.transforms import FFT_MIN_LENGTH, SpectralBasis, minor_axis_plan

# Smallest 1D grids (nodes) on which a default solve is spectral rather than the dense inverse
# (in 2D and 3D a dense inverse of N^2 entries is never the faster one). Measured on the
# 2-core x86_64 CPU (docs/benchmarks.md, "Implicit solves: scaling with the grid"):
# * a step with the solve (F != 0): two transforms against one matrix product; the sine
#   transform pair by FFT against the product, 100 rows: 1.05 / 0.28 ms at n = 256 (below
#   FFT_MIN_LENGTH the transforms are products too), 0.97 / 0.74 ms at 512, 1.7 / 2.9 ms at
#   1024, 17 / 74 ms at 4096 (benchmarks/bench_transforms.py);
# * a modal rollout (the heat equation: one transform per step, no solve), the heat1d update
#   timed alternately, spectral / dense: 0.90 at 64 nodes, 0.86 at 128, 0.80 at 256, 0.50 at
#   512, 0.34 at 1024, 0.12 at 4096 (benchmarks/compare_update.py). 64 nodes, heat1d's
#   default, keeps its dense inverse (and so its results, bit for bit).
SPECTRAL_MIN_NODES_1D = 512
MODAL_SPECTRAL_MIN_NODES_1D = 128


def state_matrix(matrix, state_shape: tuple[int, ...]) -> tuple[np.ndarray, int]:
    """``(matrix as float64, n)`` for a linear map on states of ``state_shape`` (``n`` values);
    ``ValueError`` unless it is ``(n, n)``."""
    matrix = np.asarray(matrix, dtype=np.float64)
    n = int(np.prod(state_shape))
    if matrix.shape != (n, n):
        raise ValueError(f"matrix must have shape {(n, n)}, got {matrix.shape}")
    return matrix, n


def check_implicit_growth(eigenvalues: np.ndarray, dt: float) -> None:
    """Refuses a ``dt`` at which the semi-implicit step misstates a growing mode.

    The step multiplies a mode of real eigenvalue ``lambda`` of ``A`` by ``1 / (1 - dt lambda)``
    where the equation multiplies it by ``e^{dt lambda}``. For ``dt lambda >= 1`` that factor is
    negative or infinite: the mode flips sign at every step (or the solve is singular) instead
    of growing, with no error downstream, so it is a ``ValueError``. For ``1/2 < dt lambda < 1``
    the factor is over 2 and more than 20 % above ``e^{dt lambda}`` (a ``UserWarning``).
    Decaying modes (``lambda <= 0``) are damped at any ``dt``.

    Args:
        eigenvalues: eigenvalues of ``A`` (any shape; complex ones with a nonzero imaginary
            part are not looked at).
        dt: time step (> 0).
    """
    eigenvalues = np.asarray(eigenvalues).ravel()
    scale = max(float(np.abs(eigenvalues).max(initial=0.0)), 1e-300)
    real = eigenvalues[np.abs(np.imag(eigenvalues)) <= 1e-9 * scale].real
    if real.size == 0:
        return
    largest = float(real.max())
    growth = dt * largest
    if growth <= 0.5:
        return
    remedy = (
        f"a dt of at most {0.5 / largest:.6g} (dt lambda <= 1/2) follows the mode within about "
        "20 % per step; or move the growth term from linear to nonlinear, or use an "
        "exponential scheme ('etd1', 'etdrk2': exact for the linear part); large positive "
        "eigenvalues at the finest scales mean a diffusion coefficient of the wrong sign"
    )
    if growth >= 1.0 - 1e-12:
        raise ValueError(
            f"dt must be < 1 / lambda = {1 / largest:.6g} for the semi-implicit step, got dt "
            f"{dt}: the linear part has the growing eigenvalue lambda = {largest:.6g} (dt "
            f"lambda = {growth:.3g}), and the step multiplies that mode by 1 / (1 - dt lambda), "
            f"which is {'infinite' if abs(1 - growth) < 1e-12 else f'{1 / (1 - growth):.3g}'} "
            f"where the equation grows it by e^(dt lambda) = {math.exp(growth):.3g}; {remedy}"
        )
    warnings.warn(
        f"dt lambda = {growth:.3g} for the linear part's growing eigenvalue lambda = "
        f"{largest:.6g}: the semi-implicit step grows that mode by 1 / (1 - dt lambda) = "
        f"{1 / (1 - growth):.3g} per step where the equation grows it by e^(dt lambda) = "
        f"{math.exp(growth):.3g}; {remedy}",
        stacklevel=3,
    )


def _dense_eigenvalues(matrix: np.ndarray, dt: float) -> np.ndarray | None:
    """The eigenvalues :func:`check_implicit_growth` needs of a dense ``A``, or None where it
    needs none or they would cost more than the inverse (a non-symmetric ``A`` of over 1024
    rows: unchecked). A symmetric ``A`` is tested first by a Cholesky factorisation of
    ``I - 2 dt A``, which exists exactly when every ``dt lambda < 1/2``."""
    scale = max(float(np.abs(matrix).max(initial=0.0)), 1e-300)
    if np.allclose(matrix, matrix.T, atol=1e-10 * scale):
        try:
            np.linalg.cholesky(np.eye(matrix.shape[0]) - 2.0 * dt * matrix)
            return None
        except np.linalg.LinAlgError:
            return np.linalg.eigvalsh(0.5 * (matrix + matrix.T))
    if matrix.shape[0] > 1024:
        return None
    return np.linalg.eigvals(matrix)


class DenseImplicitSolver:
    """Precomputed dense inverse: one ``(n, n)`` matrix-vector product per step.

    Right for small states (1D problems, coupled channels such as a beam's ``(y, v)``): with
    rollouts vmapped the product is one GEMM per step. For a 2D field of ``n`` nodes the cost is
    ``2 n^2`` per step; use :class:`SeparableImplicitSolver` there.

    Args:
        matrix: ``(n, n)`` float array, the linear operator ``A`` on the flattened state.
        dt: time step (> 0).
        state_shape: shape of one state, ``prod(state_shape) == n``.
    """

    def __init__(self, matrix: np.ndarray, dt: float, state_shape: tuple[int, ...]):
        matrix, n = state_matrix(matrix, state_shape)
        self.state_shape = tuple(state_shape)
        eigenvalues = _dense_eigenvalues(matrix, dt)
        if eigenvalues is not None:
            check_implicit_growth(eigenvalues, dt)
        self.inverse = np.linalg.inv(np.eye(n) - dt * matrix)

    def __call__(self, rhs: jax.Array) -> jax.Array:
        inverse = jnp.asarray(self.inverse, dtype=rhs.dtype)
        return (inverse @ rhs.reshape(-1)).reshape(self.state_shape)


class DenseLinearMap:
    """``x -> M x`` on states of ``state_shape``, ``M`` a precomputed float64 matrix."""

    def __init__(self, matrix: np.ndarray, state_shape: tuple[int, ...]):
        self.matrix = np.asarray(matrix, dtype=np.float64)
        self.state_shape = tuple(state_shape)

    def __call__(self, x: jax.Array) -> jax.Array:
        matrix = jnp.asarray(self.matrix, dtype=x.dtype)
        return (matrix @ x.reshape(-1)).reshape(self.state_shape)


class SeparableImplicitSolver:
    """``(I - dt A)^{-1}`` for a Kronecker sum ``A = sum_k A_k``, each ``A_k`` acting along axis k.

    Each ``A_k`` is a symmetric 1D matrix along axis ``k`` of a field (e.g. the 1D Laplacian with
    Dirichlet, Neumann or periodic ends), diagonalised once, ``A_k = Q_k diag(l_k) Q_k^T``. The
    solve is a change of basis per axis, a pointwise division by ``1 - dt sum_k l_k`` and the
    change back: ``4 n^{3/2}`` flops per step on an ``n``-node square grid instead of ``2 n^2``
    for a dense inverse.

    Args:
        axis_matrices: one symmetric ``(n_k, n_k)`` matrix per field axis.
        dt: time step (> 0).
        n_channels: the state is ``(n_channels, *field_shape)``; each channel is solved alike.

    Differentiable in reverse mode (``jax.grad``, ``jax.vjp``: the solve is its own VJP), not in
    forward mode (``jax.jvp``, ``jax.jacfwd``).
    """

    def __init__(self, axis_matrices, dt: float, n_channels: int = 1):
        self.bases = []
        eigenvalue_sum = np.zeros(())
        for k, matrix in enumerate(axis_matrices):
            matrix = np.asarray(matrix, dtype=np.float64)
            if not np.allclose(matrix, matrix.T, atol=1e-10 * np.abs(matrix).max()):
                raise ValueError(f"axis matrix {k} must be symmetric for a separable solve")
            eigenvalues, basis = np.linalg.eigh(matrix)
            self.bases.append(basis)
            shape = [1] * len(axis_matrices)
            shape[k] = -1
            eigenvalue_sum = eigenvalue_sum + eigenvalues.reshape(shape)
        self.field_shape = tuple(b.shape[0] for b in self.bases)
        self.n_channels = n_channels
        check_implicit_growth(eigenvalue_sum, dt)
        inverse_symbol = 1.0 / (1.0 - dt * eigenvalue_sum)
        # the order of the solve (see _solve): every change of basis on the minor axis
        self._plan, order = minor_axis_plan(len(self.bases))
        self.axis_order = order  # the field axis at each position of the modal coefficients
        # 1 / (1 - dt sum_k l_k) per mode, in the axis order the change of basis leaves
        # (modal_shape[1:]): the solve in modal coordinates is c -> modal_symbol * c
        self.modal_symbol = np.transpose(inverse_symbol, order)

    def __call__(self, rhs: jax.Array) -> jax.Array:
        return _symmetric_solve(self, rhs)

    # -- modal coordinates: c = Q^T x, in which the solve is a pointwise product -------------

    @property
    def modal_shape(self) -> tuple[int, ...]:
        """Shape of the modal coefficients of one state: ``(n_channels, *field_shape)`` with
        the field axes in the order the change of basis leaves them (see :meth:`to_modal`)."""
        return (self.n_channels, *self.modal_symbol.shape)

    def to_modal(self, x: jax.Array) -> jax.Array:
        """``c = Q^T x``, ``(..., *field_shape)`` -> ``(..., *modal_shape[1:])`` (any leading
        axes: channels, or footprints). ``Q`` is orthogonal, so inner products (and white
        noise) are the same in both coordinates; the field axes of ``c`` come out in the order
        of the swaps that kept every matmul on the minor axis."""
        n_axes = len(self.bases)
        field = x
        for swapped, k in self._plan:
            if swapped is not None:
                field = jnp.swapaxes(field, swapped - n_axes, -1)
            field = field @ jnp.asarray(self.bases[k], dtype=x.dtype)  # Q_k^T along axis k
        return field

    def from_modal(self, c: jax.Array, rows=None) -> jax.Array:
        """``x = Q c``, the inverse (and transpose) of :meth:`to_modal`; same leading axes.

        ``rows``: optionally one index array (or None: every node) per field axis; ``x`` is
        then formed only at those nodes, ``x[..., ix_(*rows)]``, at the cost of the rows kept.
        """
        n_axes = len(self.bases)
        field = c
        for swapped, k in reversed(self._plan):
            basis = self.bases[k] if rows is None or rows[k] is None else self.bases[k][rows[k]]
            field = field @ jnp.asarray(basis.T, dtype=c.dtype)  # Q_k along axis k
            if swapped is not None:
                field = jnp.swapaxes(field, swapped - n_axes, -1)
        return field


def _solve(solver: SeparableImplicitSolver, rhs: jax.Array) -> jax.Array:
    """``Q diag(symbol) Q^T rhs`` with ``Q = Q_0 x Q_1 x ...``, every change of basis a matmul
    on the minor axis: the axes are transformed last to first, each swapped into the minor
    position in turn, and the division done in that swapped order, so that the way back
    undoes the swaps (two transposes per solve in 2D instead of four; measured 6 % faster on
    the heat2d update). Channels first, the field axes last."""
    symbol = jnp.asarray(solver.modal_symbol, dtype=rhs.dtype)
    return solver.from_modal(symbol * solver.to_modal(rhs))


# The solve is linear and symmetric, so its VJP is the solve itself: this keeps the backward
# pass on the same minor-axis matmuls (autodiff's transpose reorders them) and keeps no residual.
# Measured on heat2d (2 CPU devices): fastest update 334-345 ms against 358-362 ms without it.
# A custom_vjp admits reverse mode only: jax.jvp / jacfwd through this solve raise.
@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _symmetric_solve(solver, rhs):
    return _solve(solver, rhs)


def _symmetric_solve_fwd(solver, rhs):
    return _solve(solver, rhs), None


def _symmetric_solve_bwd(solver, _, cotangent):
    return (_solve(solver, cotangent),)


_symmetric_solve.defvjp(_symmetric_solve_fwd, _symmetric_solve_bwd)


def use_spectral(grid: Grid, instead_of: str = "dense", *, modal: bool = False) -> bool:
    """Whether a default (``"auto"``) solve on ``grid`` is spectral, where the linear part
    allows it, rather than ``instead_of``:

    * ``"dense"``: in 2D and 3D always; in 1D from :data:`SPECTRAL_MIN_NODES_1D` nodes, or
      from :data:`MODAL_SPECTRAL_MIN_NODES_1D` if the rollout steps in the spectral basis
      (``modal``);
    * ``"separable"``: where an axis has at least :data:`~stso_jax.transforms.FFT_MIN_LENGTH`
      nodes. On shorter axes the spectral basis applies its transforms as matrix products,
      the same GEMMs as the separable eigen-solve (the heat2d update, timed alternately,
      spectral / separable: 0.97 at 25 x 25 and 64 x 64, 1.04 at 128 x 128), so the
      separable solve is kept there.
    """
    if instead_of == "separable":
        return max(grid.shape) >= FFT_MIN_LENGTH
    if instead_of != "dense":
        raise ValueError(f"instead_of must be 'dense' or 'separable', got {instead_of!r}")
    minimum = MODAL_SPECTRAL_MIN_NODES_1D if modal else SPECTRAL_MIN_NODES_1D
    return grid.ndim > 1 or grid.size >= minimum


def diagonal_symbol(
    linear_fn: Callable[[jax.Array], jax.Array],
    basis: SpectralBasis,
    state_shape: tuple[int, ...],
    *,
    rtol: float = 1e-9,
) -> np.ndarray | None:
    """The eigenvalues of ``linear_fn`` if it is diagonal in ``basis``, else None.

    ``linear_fn`` maps one state ``(C, *grid.shape)`` to one state (a linear map). With a
    random coefficient field ``c_1`` (entries of modulus in [1, 2], so none is near 0) the
    symbol is read off as ``lambda = Q^T A Q c_1 / c_1``; it is accepted if a second,
    independent probe ``c_2`` satisfies ``|Q^T A Q c_2 - lambda c_2| <= rtol max|lambda|
    max|c_2|``. An operator that is not diagonal fails that almost surely; a diagonal one passes
    up to the float64 round-off of the transforms (~1e-15 relative). Several channels are
    diagonal when each channel's part acts on that channel alone (two species that diffuse at
    their own rates); a coupling between channels (a beam's displacement and velocity) fails.
    Evaluated eagerly in float64 (call it outside ``jit``).

    Returns:
        ``lambda``, float64 of ``basis.shape`` (the coefficients' layout) for one channel,
        ``(C, *basis.shape)`` for ``C > 1``; or None.
    """
    if tuple(state_shape[1:]) != basis.grid.shape:
        return None
    shape = (state_shape[0], *basis.shape)  # coefficients of one state
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):

        @jax.jit
        def apply(c):  # both probes at once, compiled once
            y = jax.vmap(linear_fn)(basis.inverse(c))
            return basis.forward(jnp.asarray(y, jnp.float64))

        probe = rng.uniform(1.0, 2.0, shape) * rng.choice([-1.0, 1.0], shape)
        check = rng.standard_normal(shape)
        images = np.asarray(apply(jnp.asarray(np.stack([probe, check]))), dtype=np.float64)
        symbol = images[0] / probe
        residual = np.abs(images[1] - symbol * check).max()
    scale = max(np.abs(symbol).max() * np.abs(check).max(), np.finfo(np.float64).tiny)
    if not np.all(np.isfinite(symbol)) or residual > rtol * scale:
        return None
    return symbol[0] if shape[0] == 1 else symbol


def channel_symbol(symbol: np.ndarray, basis: SpectralBasis) -> np.ndarray:
    """``symbol`` of ``basis.shape`` (one channel) or ``(C, *basis.shape)`` as float64
    ``(C, *basis.shape)``; ``ValueError`` for any other shape."""
    symbol = np.asarray(symbol, dtype=np.float64)
    if symbol.shape == basis.shape:
        return symbol[None]
    if symbol.ndim != len(basis.shape) + 1 or symbol.shape[1:] != basis.shape:
        raise ValueError(
            f"symbol must have shape {basis.shape} or (channels, *{basis.shape}), got "
            f"{symbol.shape}"
        )
    return symbol


class SpectralImplicitSolver:
    """``(I - dt A)^{-1}`` for an ``A`` diagonal in a :class:`~stso_jax.transforms.
    SpectralBasis` ``Q`` with eigenvalues ``lambda``: ``x = Q diag(1 / (1 - dt lambda)) Q^T
    rhs``, one forward and one inverse transform per solve (``O(N log N)`` where the axes take
    FFTs, :data:`~stso_jax.transforms.FFT_MIN_LENGTH`).

    The same pair of transforms gives modal coordinates ``c = Q^T x`` (:meth:`to_modal`) in
    which the solve is the pointwise product with :attr:`modal_symbol`, as for
    :class:`SeparableImplicitSolver` (the modal axes in the basis's ``axis_order``).

    Args:
        basis: the grid's transform basis.
        symbol: ``lambda``, float of ``basis.shape`` (:func:`diagonal_symbol`, or e.g.
            ``eps * basis.laplacian_symbol()``), or ``(C, *basis.shape)`` for ``C`` channels
            each on its own; real, so the solve is symmetric.
        dt: time step (> 0).

    Differentiable in forward and reverse mode (the transforms are FFTs, which JAX
    differentiates).
    """

    def __init__(self, basis: SpectralBasis, symbol: np.ndarray, dt: float):
        symbol = channel_symbol(symbol, basis)
        check_implicit_growth(symbol, dt)
        self.basis = basis
        self.modal_symbol = 1.0 / (1.0 - dt * symbol)

    @property
    def modal_shape(self) -> tuple[int, ...]:
        """``(C, *basis.shape)``: modal coefficients of one state."""
        return self.modal_symbol.shape

    def to_modal(self, x: jax.Array) -> jax.Array:
        """``c = Q^T x`` on the last ``grid.ndim`` axes (any leading axes)."""
        return self.basis.forward(x)

    def from_modal(self, c: jax.Array) -> jax.Array:
        """``x = Q c``, the inverse (and transpose) of :meth:`to_modal`."""
        return self.basis.inverse(c)

    def __call__(self, rhs: jax.Array) -> jax.Array:
        symbol = jnp.asarray(self.modal_symbol, dtype=rhs.dtype)
        return self.from_modal(symbol * self.to_modal(rhs))
