"""Initial actuator placements: a uniform random draw in a box, or evenly spaced.

``"random"`` draws each coordinate uniformly in ``[init_low L, init_high L]``
(:meth:`~stso_jax.actuation.AbstractActuation.init_params`). ``"even"`` puts the actuators at
the centres of equal segments of the whole domain, as controlgym places its fixed actuators:
on an axis of length ``L`` with ``m`` actuators, ``x_i = (i + 1/2) L / m``, ``i = 0..m-1``; on a
``d``-dimensional grid ``N = m^d`` actuators form the tensor lattice of those centres. With the
position learning rate at 0 this is the fixed-actuator baseline a co-design is compared with.
Training starts from the nodes nearest those centres (:func:`even_nodes`), chosen so that the
snapped layout keeps the symmetry of the centres.
"""

from __future__ import annotations

import numpy as np

from stso_jax.grid import Grid

PLACEMENTS = ("random", "even")


def even_count(ndim: int, n_actuators: int) -> int:
    """``m`` with ``n_actuators = m^ndim`` (the even lattice's actuators per axis);
    ``ValueError`` naming ``n_actuators`` if it is not such a power."""
    m = round(n_actuators ** (1.0 / ndim))
    if m < 1 or m**ndim != n_actuators:
        raise ValueError(
            f"n_actuators must be a {'square' if ndim == 2 else 'cube'} number "
            f"(m^{ndim} actuators on an even lattice of m per axis) for placement='even' on a "
            f"{ndim}-axis grid, got {n_actuators}"
        )
    return m


def even_positions(grid: Grid, n_actuators: int) -> np.ndarray:
    """``(n_actuators, grid.ndim)`` float64 positions at the centres of ``m`` equal segments
    per axis (module docstring), ``n_actuators = m^ndim``; ``ValueError`` naming
    ``n_actuators`` if it is not such a power."""
    m = even_count(grid.ndim, n_actuators)
    centres = [(np.arange(m) + 0.5) * length / m for length in grid.lengths]
    lattice = np.meshgrid(*centres, indexing="ij")
    return np.stack([axis.reshape(-1) for axis in lattice], axis=-1)


def even_nodes(grid: Grid, n_actuators: int) -> np.ndarray:
    """The grid nodes nearest :func:`even_positions`, ``(n_actuators, grid.ndim)`` float64.

    A centre half-way between two nodes (e.g. ``L / 4`` on 8 cell-centred Neumann nodes) goes
    to the one nearer the middle of a wall axis, so that the layout stays mirror-symmetric,
    and to the next one up on a periodic axis, so that the gaps round the ring stay equal;
    rounding half to even, as :meth:`~stso_jax.grid.Grid.snap` does, breaks both.
    """
    centres = even_positions(grid, n_actuators)
    out = np.empty_like(centres)
    for axis, (n, h, low, kind) in enumerate(
        zip(grid.shape, grid.spacing, grid.lower, grid.boundaries)
    ):
        index = (centres[:, axis] - low) / h
        nearest = np.floor(index + 0.5)
        tie = np.abs(index - np.floor(index) - 0.5) < 1e-9
        if kind == "periodic":
            nearest = np.mod(np.where(tie, np.ceil(index), nearest), n)
        else:
            toward_middle = np.where(index < (n - 1) / 2, np.ceil(index), np.floor(index))
            nearest = np.clip(np.where(tie, toward_middle, nearest), 0, n - 1)
        out[:, axis] = low + nearest * h
    return out
