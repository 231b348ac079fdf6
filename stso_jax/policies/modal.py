"""A feedback on the lowest spatial modes of the state."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from stso_jax import transforms
from stso_jax.policies._common import dense_head


def lowest_modes(n: int, boundary: str, count: int) -> np.ndarray:
    """The ``(n, count)`` float64 columns of an axis's orthonormal transform
    (:func:`~stso_jax.transforms.transform_matrix`) of the ``count`` lowest wavenumbers, lowest
    first (a periodic axis's cosine before its sine of the same frequency)."""
    order = np.argsort(transforms.frequencies(n, boundary), kind="stable")[:count]
    return transforms.transform_matrix(n, boundary)[:, order]


class ModalMLP(nn.Module):
    """An MLP on the coefficients of the state's lowest spatial modes.

    Each channel of the state ``(n_channels, *shape)`` is projected onto the ``modes[k]``
    lowest eigenvectors of the second difference along axis ``k`` (sines on a Dirichlet axis,
    cosines on a Neumann one, the real Fourier basis on a periodic one; the bases of
    :mod:`stso_jax.transforms`), the coefficients are divided by ``sqrt(prod(shape))`` (a
    constant field of value 1 then has coefficients of order 1), and the dense head of
    :class:`~stso_jax.policies.MLP` maps them (and ``t / T`` with ``use_time``) to the
    outputs. The input has ``n_channels * prod(modes)`` numbers whatever the grid, and the
    projection costs ``O(prod(shape) * modes[0])`` per state: the policy for fields whose
    feedback is smooth (diffusion, where the high modes decay before an actuator can act on
    them), on grids too fine for a dense layer on every node.

    Attributes:
        n_outputs: number of actuators N.
        shape: the grid's shape ``(n_1, ..., n_d)``.
        boundaries: the grid's boundary kind per axis (``"dirichlet"``, ``"neumann"``,
            ``"periodic"``).
        modes: modes kept per axis (each in ``[1, n_k]``).
        hidden: hidden layer widths.
        zero_init_output: start with a zero output layer.
        use_time: append ``t / T`` to the coefficients.
    """

    n_outputs: int
    shape: tuple[int, ...]
    boundaries: tuple[str, ...]
    modes: tuple[int, ...]
    hidden: Sequence[int] = (64, 64)
    zero_init_output: bool = False
    use_time: bool = False

    def check_grid(self, grid) -> None:
        """``ValueError`` unless the policy's shape and boundaries are ``grid``'s: modes of
        another boundary kind are not the field's (:class:`~stso_jax.problem.Problem` calls
        this for any policy that has it)."""
        if tuple(self.shape) != tuple(grid.shape):
            raise ValueError(
                f"ModalMLP shape {tuple(self.shape)} must be the grid's shape {grid.shape}"
            )
        if tuple(self.boundaries) != tuple(grid.boundaries):
            raise ValueError(
                f"ModalMLP boundaries {tuple(self.boundaries)} must be the grid's boundaries "
                f"{tuple(grid.boundaries)} (its modes are those of each axis's boundary)"
            )

    def __post_init__(self):
        if not (len(self.shape) == len(self.boundaries) == len(self.modes)):
            raise ValueError(
                f"shape, boundaries and modes must have one entry per axis, got {self.shape}, "
                f"{self.boundaries}, {self.modes}"
            )
        for n, m in zip(self.shape, self.modes):
            if isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= n:
                raise ValueError(f"modes must be integers in [1, {n}] per axis, got {self.modes}")
        super().__post_init__()

    def __call__(self, x: jax.Array, t: jax.Array | float = 0.0) -> jax.Array:
        return self.head(self.coefficients(x), t)

    def coefficients(self, x: jax.Array) -> jax.Array:
        """The scaled coefficients ``(n_channels, *modes)`` the dense head reads, of a state
        ``(n_channels, *shape)``."""
        ndim = len(self.shape)
        z = x
        for k, (n, boundary, m) in enumerate(zip(self.shape, self.boundaries, self.modes)):
            basis = jnp.asarray(lowest_modes(n, boundary, m), x.dtype)
            axis = x.ndim - ndim + k
            z = jnp.moveaxis(jnp.tensordot(z, basis, axes=([axis], [0])), -1, axis)
        return z / math.sqrt(math.prod(self.shape))

    @nn.compact
    def head(self, z: jax.Array, t: jax.Array | float = 0.0) -> jax.Array:
        """The dense head on coefficients ``z`` as :meth:`coefficients` gives them."""
        return dense_head(z, t, self.hidden, self.n_outputs, self.zero_init_output, self.use_time)


def coefficient_reader(policy: ModalMLP, bases, axis_order) -> Callable | None:
    """``c -> policy.coefficients(Q c)`` as a gather, for modal coordinates ``c = Q^T x`` in
    the orthonormal per-axis bases ``bases`` (``bases[k]``: ``(n_k, n_k)``, columns the modes
    of field axis ``k``) whose axes are in the order ``axis_order`` (``axis_order[p]``: the
    field axis at position ``p`` of ``c``), as
    :class:`~stso_jax.solvers.SeparableImplicitSolver` has them.

    Each of the policy's modes along an axis is one of the basis's up to sign (the
    eigenvectors of a second difference with distinct eigenvalues); the reader then picks and
    signs those coefficients, in place of forming ``x = Q c`` and projecting it. Returns None
    where a policy mode is not one basis vector (e.g. a periodic axis, whose cosine and sine
    of one frequency share an eigenvalue), or the shapes differ.
    """
    if tuple(b.shape[0] for b in bases) != tuple(policy.shape):
        return None
    picks, signs = [], []
    for n, boundary, m, basis in zip(policy.shape, policy.boundaries, policy.modes, bases):
        overlap = lowest_modes(n, boundary, m).T @ np.asarray(basis, np.float64)  # (m, n)
        index = np.argmax(np.abs(overlap), axis=1)
        sign = np.sign(overlap[np.arange(m), index])
        selection = np.zeros_like(overlap)
        selection[np.arange(m), index] = sign
        if np.abs(overlap - selection).max() > 1e-6 or len(set(index)) < m:
            return None
        picks.append(index)
        signs.append(sign)
    order = tuple(axis_order)
    to_field = tuple(np.argsort(order))
    sign = signs[order[0]]
    for p in order[1:]:
        sign = np.multiply.outer(sign, signs[p])
    sign = np.transpose(sign, to_field) / math.sqrt(math.prod(policy.shape))
    index = np.ix_(*(picks[p] for p in order))

    def read(c: jax.Array) -> jax.Array:
        picked = c[(slice(None), *index)]  # (n_channels, *modes in axis_order)
        picked = jnp.transpose(picked, (0, *(1 + a for a in to_field)))
        return picked * jnp.asarray(sign, c.dtype)

    return read
