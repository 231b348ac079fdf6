"""Rectangular grids in one and two dimensions.

Where the nodes sit depends on the boundary condition, so that every node is a degree of freedom
and every node owns a cell of the same volume ``dV``:

* ``"dirichlet"`` — interior vertices ``x_j = j dx``, ``j = 1..n``, ``dx = L / (n + 1)``; the
  boundary values live on the (absent) vertices ``x_0 = 0`` and ``x_{n+1} = L``.
* ``"neumann"`` — cell centres ``x_j = (j + 1/2) dx``, ``j = 0..n-1``, ``dx = L / n``; the
  boundary sits on the cell faces ``0`` and ``L`` and a flux condition is a mirror ghost cell.
* ``"periodic"`` — ``x_j = j dx``, ``j = 0..n-1``, ``dx = L / n``.

Fields on a grid are arrays of shape ``grid.shape`` (``(n,)`` in 1D, ``(nx, ny)`` in 2D, axis 0
is x). Points are ``(..., ndim)`` arrays in the same length units as ``lengths``.
"""

from __future__ import annotations

import dataclasses
import math
from functools import cached_property

import numpy as np

from stso_jax import _checks

BOUNDARIES = ("dirichlet", "neumann", "periodic")


@dataclasses.dataclass(frozen=True)
class Grid:
    """A tensor-product grid of ``prod(shape)`` nodes on ``[0, L_0] x ... x [0, L_{d-1}]``.

    Attributes:
        shape: nodes per axis, each >= 2 (>= 3 for Neumann, so a cell has two neighbours).
        lengths: domain side lengths, same units as positions (e.g. metres), each > 0.
        boundary: ``"dirichlet"``, ``"neumann"`` or ``"periodic"``; fixes where nodes sit.
    """

    shape: tuple[int, ...]
    lengths: tuple[float, ...]
    boundary: str = "dirichlet"

    def __post_init__(self):
        object.__setattr__(self, "shape", tuple(self.shape))
        object.__setattr__(self, "lengths", tuple(float(v) for v in self.lengths))
        if len(self.shape) not in (1, 2):
            raise ValueError(f"grid shape must have 1 or 2 axes, got {self.shape}")
        if len(self.lengths) != len(self.shape):
            raise ValueError(
                f"grid lengths must have one entry per axis ({len(self.shape)}), got {self.lengths}"
            )
        for axis, n in enumerate(self.shape):
            _checks.positive_int(f"grid size along axis {axis}", n, minimum=2)
        for axis, length in enumerate(self.lengths):
            _checks.positive(f"grid length along axis {axis}", length)
        _checks.one_of("boundary", self.boundary, BOUNDARIES)

    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def size(self) -> int:
        """Number of nodes."""
        return math.prod(self.shape)

    @property
    def spacing(self) -> tuple[float, ...]:
        """Node spacing per axis."""
        if self.boundary == "dirichlet":
            return tuple(length / (n + 1) for n, length in zip(self.shape, self.lengths))
        return tuple(length / n for n, length in zip(self.shape, self.lengths))

    @property
    def dx(self) -> float:
        """Spacing along axis 0 (the only spacing in 1D)."""
        return self.spacing[0]

    @property
    def dV(self) -> float:
        """Cell volume: ``dx`` in 1D, ``dx * dy`` in 2D."""
        return math.prod(self.spacing)

    @cached_property
    def axes(self) -> tuple[np.ndarray, ...]:
        """Node coordinates per axis, float64 arrays of shape ``(shape[i],)``."""
        out = []
        for n, h in zip(self.shape, self.spacing):
            j = np.arange(n, dtype=np.float64)
            if self.boundary == "dirichlet":
                out.append((j + 1.0) * h)
            elif self.boundary == "neumann":
                out.append((j + 0.5) * h)
            else:
                out.append(j * h)
        return tuple(out)

    @property
    def x(self) -> np.ndarray:
        """Node coordinates along axis 0."""
        return self.axes[0]

    @cached_property
    def points(self) -> np.ndarray:
        """Node coordinates, shape ``(*shape, ndim)``."""
        return np.stack(np.meshgrid(*self.axes, indexing="ij"), axis=-1)

    @property
    def lower(self) -> np.ndarray:
        """Smallest node coordinate per axis, shape ``(ndim,)``."""
        return np.array([a[0] for a in self.axes])

    @property
    def upper(self) -> np.ndarray:
        """Largest node coordinate per axis, shape ``(ndim,)``."""
        return np.array([a[-1] for a in self.axes])

    def snap(self, position):
        """Nearest node to each position (jnp or np), per axis; positions ``(..., ndim)``.

        Positions outside the node range snap to the first or last node.
        """
        import jax.numpy as jnp

        lower = jnp.asarray(self.lower, dtype=jnp.result_type(position))
        spacing = jnp.asarray(self.spacing, dtype=lower.dtype)
        top = jnp.asarray(self.shape, dtype=lower.dtype) - 1
        index = jnp.clip(jnp.round((position - lower) / spacing), 0, top)
        return lower + index * spacing

    def contains(self, position: np.ndarray) -> np.ndarray:
        """Whether each position ``(..., ndim)`` lies in the closed node range, up to the
        rounding of the positions' own dtype (a float32 node can round past the float64 bound)."""
        position = np.asarray(position)
        dtype = position.dtype if np.issubdtype(position.dtype, np.floating) else np.float64
        eps = max(float(np.finfo(dtype).eps), 1e-9)
        tol = 4 * eps * np.maximum(np.asarray(self.lengths), np.abs(self.upper))
        position = position.astype(np.float64)
        return np.all((position >= self.lower - tol) & (position <= self.upper + tol), axis=-1)


def Grid1D(n: int, length: float = 1.0, boundary: str = "dirichlet") -> Grid:
    """A 1D grid of ``n`` nodes on ``[0, length]``."""
    return Grid((n,), (length,), boundary)


def Grid2D(nx: int, ny: int, lx: float = 1.0, ly: float = 1.0, boundary: str = "dirichlet") -> Grid:
    """A 2D grid of ``nx * ny`` nodes on ``[0, lx] x [0, ly]``; fields have shape ``(nx, ny)``."""
    return Grid((nx, ny), (lx, ly), boundary)
