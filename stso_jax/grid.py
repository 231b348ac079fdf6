"""Rectangular grids in one, two and three dimensions.

Where the nodes sit along an axis depends on that axis's boundary condition, so that every node
is a degree of freedom and every node owns a cell of the same volume ``dV``:

* ``"dirichlet"`` — interior vertices ``x_j = j dx``, ``j = 1..n``, ``dx = L / (n + 1)``; the
  boundary values live on the (absent) vertices ``x_0 = 0`` and ``x_{n+1} = L``.
* ``"neumann"`` — cell centres ``x_j = (j + 1/2) dx``, ``j = 0..n-1``, ``dx = L / n``; the
  boundary sits on the cell faces ``0`` and ``L`` and a flux condition is a mirror ghost cell.
* ``"periodic"`` — ``x_j = j dx``, ``j = 0..n-1``, ``dx = L / n``; ``x = L`` is ``x = 0``.

One boundary condition serves every axis (``boundary="periodic"``), or each axis has its own
(``boundary=("periodic", "dirichlet")``: a channel periodic in x between walls in y).

Fields on a grid are arrays of shape ``grid.shape`` (``(n,)`` in 1D, ``(nx, ny)`` in 2D,
``(nx, ny, nz)`` in 3D; axis 0 is x). Points are ``(..., ndim)`` arrays in the same length units
as ``lengths``. On a periodic axis a position and its images ``x + k L`` are the same point.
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
        shape: nodes per axis (1 to 3 axes), each >= 2.
        lengths: domain side lengths, same units as positions (e.g. metres), each > 0.
        boundary: ``"dirichlet"``, ``"neumann"`` or ``"periodic"`` for every axis, or a tuple
            of one of them per axis; fixes where nodes sit. A tuple whose entries are all equal
            is stored as that one string.
    """

    shape: tuple[int, ...]
    lengths: tuple[float, ...]
    boundary: str | tuple[str, ...] = "dirichlet"

    def __post_init__(self):
        object.__setattr__(self, "shape", tuple(self.shape))
        object.__setattr__(self, "lengths", tuple(float(v) for v in self.lengths))
        if len(self.shape) not in (1, 2, 3):
            raise ValueError(f"grid shape must have 1, 2 or 3 axes, got {self.shape}")
        if len(self.lengths) != len(self.shape):
            raise ValueError(
                f"grid lengths must have one entry per axis ({len(self.shape)}), got {self.lengths}"
            )
        for axis, n in enumerate(self.shape):
            _checks.positive_int(f"grid size along axis {axis}", n, minimum=2)
        for axis, length in enumerate(self.lengths):
            _checks.positive(f"grid length along axis {axis}", length)
        if isinstance(self.boundary, str):
            _checks.one_of("boundary", self.boundary, BOUNDARIES)
        else:
            boundary = tuple(self.boundary)
            if len(boundary) != len(self.shape):
                raise ValueError(
                    f"boundary must be one string or one per axis ({len(self.shape)}), "
                    f"got {self.boundary!r}"
                )
            for kind in boundary:
                _checks.one_of("boundary", kind, BOUNDARIES)
            object.__setattr__(
                self, "boundary", boundary[0] if len(set(boundary)) == 1 else boundary
            )

    @property
    def boundaries(self) -> tuple[str, ...]:
        """The boundary condition of each axis."""
        if isinstance(self.boundary, str):
            return (self.boundary,) * len(self.shape)
        return self.boundary

    @property
    def periodic(self) -> tuple[bool, ...]:
        """Whether each axis is periodic."""
        return tuple(kind == "periodic" for kind in self.boundaries)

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
        return tuple(
            length / (n + 1) if kind == "dirichlet" else length / n
            for n, length, kind in zip(self.shape, self.lengths, self.boundaries)
        )

    @property
    def dx(self) -> float:
        """Spacing along axis 0 (the only spacing in 1D)."""
        return self.spacing[0]

    @property
    def dV(self) -> float:
        """Cell volume: ``dx`` in 1D, ``dx * dy`` in 2D, ``dx * dy * dz`` in 3D."""
        return math.prod(self.spacing)

    @cached_property
    def axes(self) -> tuple[np.ndarray, ...]:
        """Node coordinates per axis, float64 arrays of shape ``(shape[i],)``."""
        out = []
        for n, h, kind in zip(self.shape, self.spacing, self.boundaries):
            j = np.arange(n, dtype=np.float64)
            if kind == "dirichlet":
                out.append((j + 1.0) * h)
            elif kind == "neumann":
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

        On a wall axis a position outside the node range snaps to the first or last node; on a
        periodic axis positions first wrap into ``[0, L)`` (:meth:`wrap`), so one just below
        ``L`` snaps to the node at 0.
        """
        import jax.numpy as jnp  # on use: problem configs import grids, stso show no JAX

        lower = jnp.asarray(self.lower, dtype=jnp.result_type(position))
        spacing = jnp.asarray(self.spacing, dtype=lower.dtype)
        top = jnp.asarray(self.shape, dtype=lower.dtype) - 1
        if not any(self.periodic):
            index = jnp.clip(jnp.round((position - lower) / spacing), 0, top)
            return lower + index * spacing
        periodic = jnp.asarray(self.periodic)
        n = jnp.asarray(self.shape, dtype=lower.dtype)
        index = jnp.round((self.wrap(position) - lower) / spacing)
        index = jnp.where(periodic, jnp.mod(index, n), jnp.clip(index, 0, top))
        return lower + index * spacing

    def wrap(self, position):
        """Positions ``(..., ndim)`` (jnp) with each periodic coordinate mapped into
        ``[0, L)``; the other coordinates unchanged."""
        import jax.numpy as jnp  # on use: problem configs import grids, stso show no JAX

        if not any(self.periodic):
            return position
        lengths = jnp.asarray(self.lengths, dtype=jnp.result_type(position))
        wrapped = position - lengths * jnp.floor(position / lengths)
        # floor can round x = -tiny up to L itself; L is the node at 0
        wrapped = jnp.where(wrapped >= lengths, wrapped - lengths, wrapped)
        return jnp.where(jnp.asarray(self.periodic), wrapped, position)

    def clip(self, position):
        """Positions ``(..., ndim)`` (jnp) kept in the domain: clipped to the node range on a
        wall axis, wrapped into ``[0, L)`` on a periodic one (:meth:`wrap`)."""
        import jax.numpy as jnp  # on use: problem configs import grids, stso show no JAX

        dtype = jnp.result_type(position)
        clipped = jnp.clip(position, jnp.asarray(self.lower, dtype), jnp.asarray(self.upper, dtype))
        if not any(self.periodic):
            return clipped
        return jnp.where(jnp.asarray(self.periodic), self.wrap(position), clipped)

    def minimum_image(self, offset):
        """Offsets ``(..., ndim)`` (jnp) between two positions, each periodic component
        replaced by its image nearest to zero, in ``[-L/2, L/2]``; others unchanged."""
        import jax.numpy as jnp  # on use: problem configs import grids, stso show no JAX

        if not any(self.periodic):
            return offset
        lengths = jnp.asarray(self.lengths, dtype=jnp.result_type(offset))
        nearest = offset - lengths * jnp.round(offset / lengths)
        return jnp.where(jnp.asarray(self.periodic), nearest, offset)

    def describe_domain(self) -> str:
        """The range :meth:`contains` accepts, one axis at a time, for messages: e.g.
        ``"axis 0 in [0, 1] (periodic), axis 1 in [0.0416667, 0.958333]"``."""
        parts = []
        for axis, (low, high, side, periodic) in enumerate(
            zip(self.lower, self.upper, self.lengths, self.periodic)
        ):
            if periodic:
                parts.append(f"axis {axis} in [0, {side:.6g}] (periodic)")
            else:
                parts.append(f"axis {axis} in [{low:.6g}, {high:.6g}]")
        return ", ".join(parts)

    def matches(self, other: Grid) -> bool:
        """Whether ``other`` is this grid: the same shape and boundaries, and side lengths
        equal to 1e-9 relative (a side computed two ways, ``3 * 0.1`` and ``0.3``, is one)."""
        return (
            isinstance(other, Grid)
            and other.shape == self.shape
            and other.boundaries == self.boundaries
            and all(math.isclose(a, b, rel_tol=1e-9) for a, b in zip(other.lengths, self.lengths))
        )

    def contains(self, position: np.ndarray) -> np.ndarray:
        """Whether each position ``(..., ndim)`` lies in the domain: in the closed node range on
        a wall axis, in ``[0, L]`` on a periodic axis, up to the rounding of the positions' own
        dtype (a float32 node can round past the float64 bound)."""
        position = np.asarray(position)
        dtype = position.dtype if np.issubdtype(position.dtype, np.floating) else np.float64
        eps = max(float(np.finfo(dtype).eps), 1e-9)
        lengths = np.asarray(self.lengths)
        tol = 4 * eps * np.maximum(lengths, np.abs(self.upper))
        periodic = np.asarray(self.periodic)
        lower = np.where(periodic, 0.0, self.lower)
        upper = np.where(periodic, lengths, self.upper)
        position = position.astype(np.float64)
        return np.all((position >= lower - tol) & (position <= upper + tol), axis=-1)


def Grid1D(n: int, length: float = 1.0, boundary: str = "dirichlet") -> Grid:
    """A 1D grid of ``n`` nodes on ``[0, length]``."""
    return Grid((n,), (length,), boundary)


def Grid2D(
    nx: int,
    ny: int,
    lx: float = 1.0,
    ly: float = 1.0,
    boundary: str | tuple[str, str] = "dirichlet",
) -> Grid:
    """A 2D grid of ``nx * ny`` nodes on ``[0, lx] x [0, ly]``; fields have shape ``(nx, ny)``."""
    return Grid((nx, ny), (lx, ly), boundary)


def Grid3D(
    nx: int,
    ny: int,
    nz: int,
    lx: float = 1.0,
    ly: float = 1.0,
    lz: float = 1.0,
    boundary: str | tuple[str, str, str] = "dirichlet",
) -> Grid:
    """A 3D grid of ``nx * ny * nz`` nodes on ``[0, lx] x [0, ly] x [0, lz]``; fields have shape
    ``(nx, ny, nz)``."""
    return Grid((nx, ny, nz), (lx, ly, lz), boundary)


def check_grid(grid, owner: str, *, ndim: int | None = None) -> Grid:
    """``grid`` if it is a :class:`Grid` (with ``ndim`` axes when given), else a
    ``ValueError`` naming ``owner``."""
    if not isinstance(grid, Grid):
        raise ValueError(f"{owner}'s grid must be a stso_jax.Grid, got {type(grid).__name__}")
    if ndim is not None and grid.ndim != ndim:
        raise ValueError(f"{owner} needs a {ndim}D grid, got shape {grid.shape}")
    return grid
