"""The soft robotic limb: a stochastic continuum-elastic SPDE as a particle lattice.

Continuum (paper eq. continuumPDE, SM_Hilbert_form), per unit thickness in the plane::

    rho_m s_tt = div(sigma) + rho_m g + Phi + rho^{-1/2} dW/dt,    sigma = C eps + tau C eps_t,

with Green's strain ``eps = (F^T F - I) / 2``, ``F = [s_x, s_y]``, i.e.
``eps_xx = (|s_x|^2 - 1) / 2``, ``eps_yy = (|s_y|^2 - 1) / 2``, ``eps_xy = <s_x, s_y> / 2``
(the paper's eq. greenstrain drops the 1/2 and repeats ``|s_x|^2`` in the lower-right entry;
Etzmuss et al. 2003). The isotropic stiffness of eq. stiffnesstensor, ``C_iiii = k``,
``C_ijij = C_jiij = mu / 2``, gives ``sigma_xx = k eps_xx``, ``sigma_yy = k eps_yy``,
``sigma_xy = mu eps_xy`` and the energy density ``W = k/2 (eps_xx^2 + eps_yy^2) + mu eps_xy^2``
(no Poisson coupling; the engineering shear modulus is ``mu / 2``). Kelvin–Voigt damping
``D = tau C`` adds the dissipation rate ``2 R`` with ``R = tau W(eps_t)``.

Lattice (Etzmuss et al. 2003, "Deriving a particle system from continuum mechanics"):
particles ``(i, j)``, ``i = 0..nx`` (column 0 is the root, clamped), ``j = 0..ny-1``, rest at
``r_ij = (i l, (j + 1) l)``. Finite differences give ``s_x`` on each horizontal member
``(i, j)-(i+1, j)``, ``s_y`` on each vertical member ``(i, j)-(i, j+1)``, and on each cell the
averaged edges ``F_c = [(h_bottom + h_top) / 2l, (v_left + v_right) / 2l]`` (``l^2 det F_c`` is
the cell's exact area, and rigid rotations of a column pair leave ``eps_xy`` at zero, so there is
no parasitic shear in bending). The energy is the quadrature ``sum_m w_m W_m`` with tributary
areas (bilinear cells with lumped masses): ``l^2`` per cell, ``l^2 / 2`` times the number of
cells a member borders, particle masses ``rho_m l^2 / 4`` times the number of cells a particle
touches. Forces are ``-dE/dx``; the damping force is ``-J^T (tau C w) J v`` with ``J = d eps/dx``.
Actuators change the members' rest lengths ``L_m`` (``eps = (|Delta|^2 / L_m^2 - 1) / 2``, see
:mod:`stso_jax.actuation.hydrostat`); the shear term measures angles against the nominal ``l``.

State ``(4, nx, ny)`` over the free particles: displacement ``d = s - r`` (x, y) and velocity
(x, y) — the paper's ``Z = [d, v]``, 108 states for the 9 x 3 lattice. Noise and control are
force densities on the velocity channels, ``G = 1 / rho_m`` (``noise_channels = (2, 3)``); the
grid (:func:`limb_grid`) has the free particles' rest positions as nodes and ``dV = l^2``.

Time stepping: explicit *symplectic* Euler (velocities first, then positions with the new
velocities), the explicit Euler of particle-system codes; ``substeps`` of length
``h = dt / substeps`` per control step, the impulse spread evenly over them. Forward Euler on
``(d, v)`` jointly is not used: it adds energy at every turning point of every mode
(``E_{n+1} = (1 + omega^2 h^2) E_n`` when ``v_n = 0``). For a linear mode of frequency ``omega``
with Kelvin–Voigt damping ``c = tau omega^2`` the symplectic step is a contraction of the
mode's energy ``(omega^2 d^2 + v^2) / 2`` if and only if

    h <= 2 tau / (1 + tau^2 omega^2)

(shown in ``tests/test_soft_limb.py``); the bound falls with ``omega``, so the lattice's highest
frequency ``omega_max`` (rest-state stiffness, lumped masses) sets the limit, and
:meth:`SoftLimb.max_stable_dt` returns ``substeps`` times it. Spectral stability alone would
allow ``h <= sqrt(tau^2 + 4 / omega_max^2) - tau``; the energy bound is the stricter one and is
the one enforced. Stretched members stiffen (``d sigma / d lambda = k (3 lambda^2 - 1) / 2``),
so stay below the limit by a margin for large deformations.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax import _checks
from stso_jax.grid import Grid, check_grid
from stso_jax.spde.base import AbstractSPDE

GRAVITY = 9.81 * 100.0  # the paper's gravity, 100x normal, in length units (l) per time^2


def limb_grid(n_columns: int = 9, n_rows: int = 3, spacing: float = 1.0) -> Grid:
    """The grid of the free particles: nodes at their rest positions ``(i l, (j + 1) l)``.

    A Dirichlet grid of ``n_columns x n_rows`` nodes on ``[0, (n_columns + 1) l] x
    [0, (n_rows + 1) l]`` has exactly these nodes and ``dV = l^2``; the root column sits on
    its boundary ``x = 0``.
    """
    _checks.positive_int("n_columns", n_columns, minimum=2)
    _checks.positive_int("n_rows", n_rows, minimum=2)
    _checks.positive("spacing", spacing)
    return Grid(
        (n_columns, n_rows), ((n_columns + 1) * spacing, (n_rows + 1) * spacing), "dirichlet"
    )


# -- the lattice as pure functions of particle positions ---------------------------------------


def rest_positions(nx: int, ny: int, spacing: float) -> np.ndarray:
    """Rest positions of all particles, root column included: ``(nx + 1, ny, 2)`` float64."""
    i, j = np.meshgrid(np.arange(nx + 1), np.arange(ny), indexing="ij")
    return np.stack([i * spacing, (j + 1) * spacing], axis=-1).astype(np.float64)


def quadrature_weights(nx: int, ny: int, spacing: float) -> dict[str, np.ndarray]:
    """Tributary areas of the lattice with ``nx`` free columns and ``ny`` rows.

    Returns ``horizontal (nx, ny)``, ``vertical (nx + 1, ny - 1)``, ``cell (nx, ny - 1)`` and
    ``particle (nx + 1, ny)`` (the particle's share of the cells it touches; mass / rho_m).
    """
    area = spacing**2
    rows = np.arange(ny)
    cols = np.arange(nx + 1)
    cells_by_row = (rows > 0).astype(float) + (rows < ny - 1)
    cells_by_col = (cols > 0).astype(float) + (cols < nx)
    return {
        "horizontal": np.broadcast_to(0.5 * area * cells_by_row, (nx, ny)).copy(),
        "vertical": np.broadcast_to(0.5 * area * cells_by_col[:, None], (nx + 1, ny - 1)).copy(),
        "cell": np.full((nx, ny - 1), area),
        "particle": 0.25 * area * cells_by_col[:, None] * cells_by_row[None, :],
    }


def members(positions: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Member vectors: horizontal ``(nx, ny, 2)`` and vertical ``(nx + 1, ny - 1, 2)``."""
    return positions[1:] - positions[:-1], positions[:, 1:] - positions[:, :-1]


def green_strains(
    positions: jax.Array, rest_horizontal, rest_vertical, spacing: float
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Green strains of the lattice: member ``eps_xx``, ``eps_yy`` and cell ``eps_xy``.

    Args:
        positions: all particles, ``(nx + 1, ny, 2)``.
        rest_horizontal: rest lengths of the horizontal members, broadcastable to ``(nx, ny)``.
        rest_vertical: rest lengths of the vertical members, broadcastable to
            ``(nx + 1, ny - 1)``.
        spacing: the nominal spacing ``l`` (the shear term's reference).
    Returns:
        ``(eps_xx (nx, ny), eps_yy (nx + 1, ny - 1), eps_xy (nx, ny - 1))``.
    """
    h, v = members(positions)
    eps_xx = 0.5 * (jnp.sum(h**2, axis=-1) / rest_horizontal**2 - 1.0)
    eps_yy = 0.5 * (jnp.sum(v**2, axis=-1) / rest_vertical**2 - 1.0)
    s_x = (h[:, 1:] + h[:, :-1]) / (2.0 * spacing)
    s_y = (v[1:] + v[:-1]) / (2.0 * spacing)
    eps_xy = 0.5 * jnp.sum(s_x * s_y, axis=-1)
    return eps_xx, eps_yy, eps_xy


def weighted_stress(strains, weights, tensile: float, shear: float):
    """``w C eps`` per term: ``k w eps_xx``, ``k w eps_yy``, ``2 mu w eps_xy``.

    (The shear entry is ``dW/d eps_xy = 2 mu eps_xy``, so that ``J^T`` of it is the force.)
    """
    eps_xx, eps_yy, eps_xy = strains
    return (
        tensile * weights["horizontal"] * eps_xx,
        tensile * weights["vertical"] * eps_yy,
        2.0 * shear * weights["cell"] * eps_xy,
    )


def elastic_energy(positions, rest_horizontal, rest_vertical, spacing, weights, tensile, shear):
    """``E = sum_m w_m W_m`` (energy per unit thickness), scalar."""
    eps_xx, eps_yy, eps_xy = green_strains(positions, rest_horizontal, rest_vertical, spacing)
    return 0.5 * tensile * (
        jnp.sum(weights["horizontal"] * eps_xx**2) + jnp.sum(weights["vertical"] * eps_yy**2)
    ) + shear * jnp.sum(weights["cell"] * eps_xy**2)


def internal_forces(
    positions, velocities, rest_horizontal, rest_vertical, spacing, weights, tensile, shear, tau
):
    """Elastic plus Kelvin–Voigt forces on all particles, ``(nx + 1, ny, 2)``.

    ``F = -J^T w C (eps + tau eps_t)`` with ``J = d eps / dx`` and ``eps_t = J v`` (one
    ``jvp`` and one ``vjp`` of :func:`green_strains`); the damping uses the rest lengths given.
    """

    def strain_fn(p):
        return green_strains(p, rest_horizontal, rest_vertical, spacing)

    strains, pullback = jax.vjp(strain_fn, positions)
    if tau:
        _, rates = jax.jvp(strain_fn, (positions,), (velocities,))
        strains = jax.tree.map(lambda e, r: e + tau * r, strains, rates)
    (grad,) = pullback(weighted_stress(strains, weights, tensile, shear))
    return -grad


def outline_area(positions: jax.Array) -> jax.Array:
    """Area enclosed by the lattice's outline (shoelace formula); ``(nx + 1, ny, 2)`` -> ()."""
    outline = jnp.concatenate(
        [positions[:, 0], positions[-1, 1:], positions[-2::-1, -1], positions[0, -2:0:-1]]
    )
    x, y = outline[:, 0], outline[:, 1]
    return 0.5 * jnp.sum(x * jnp.roll(y, -1) - jnp.roll(x, -1) * y)


@functools.lru_cache(maxsize=32)
def lattice_frequencies(
    nx: int, ny: int, spacing: float, tensile: float, shear: float, density: float
) -> np.ndarray:
    """Angular frequencies of the clamped lattice about rest, ascending, ``(2 nx ny,)``.

    ``omega^2`` are the eigenvalues of ``M^{-1/2} K M^{-1/2}`` with ``K`` the Hessian of the
    elastic energy in the free particles' coordinates and ``M`` the lumped masses.
    """
    weights = quadrature_weights(nx, ny, spacing)
    rest = rest_positions(nx, ny, spacing)
    with jax.enable_x64(True):
        jnp_weights = {k: jnp.asarray(w) for k, w in weights.items()}

        def potential(flat):
            positions = jnp.asarray(rest).at[1:].add(flat.reshape(nx, ny, 2))
            return elastic_energy(positions, spacing, spacing, spacing, jnp_weights, tensile, shear)

        stiffness = np.asarray(jax.jit(jax.hessian(potential))(jnp.zeros(2 * nx * ny)))
    inv_sqrt_mass = 1.0 / np.sqrt(np.repeat(density * weights["particle"][1:].reshape(-1), 2))
    omega2 = np.linalg.eigvalsh(inv_sqrt_mass[:, None] * stiffness * inv_sqrt_mass[None])
    return np.sqrt(np.clip(omega2, 0.0, None))


# -- the SPDE ----------------------------------------------------------------------------------


class SoftLimb(AbstractSPDE):
    """The stochastic soft limb on a particle lattice, root column clamped (see module doc).

    Args:
        grid: :func:`limb_grid` ``(n_columns, n_rows, l)`` — a Dirichlet grid whose nodes are
            the free particles' rest positions (equal spacing ``l`` on both axes).
        dt: control step (> 0), at most :meth:`max_stable_dt`.
        tensile: ``k`` (> 0), force per unit thickness (stress x length in 2D).
        shear: ``mu`` (> 0), same units.
        retardation: Kelvin–Voigt ``tau`` (> 0), time; the energy-stable step needs it.
        density: ``rho_m`` (> 0), mass per unit area.
        gravity: acceleration ``g >= 0`` in ``-y`` (default 100 x 9.81, the paper's).
        substeps: explicit substeps per control step (>= 1).
    """

    def __init__(
        self,
        grid: Grid,
        dt: float,
        *,
        tensile: float,
        shear: float,
        retardation: float,
        density: float = 1.0,
        gravity: float = GRAVITY,
        substeps: int = 1,
    ):
        check_grid(grid, "SoftLimb")
        if grid.ndim != 2 or grid.boundary != "dirichlet" or not np.isclose(*grid.spacing):
            raise ValueError(
                "grid must be a 2D Dirichlet grid with equal spacing on both axes "
                f"(use soft_limb.limb_grid), got shape {grid.shape}, boundary {grid.boundary!r}, "
                f"spacing {grid.spacing}"
            )
        self.tensile = float(_checks.positive("tensile", tensile))
        self.shear = float(_checks.positive("shear", shear))
        self.retardation = float(_checks.positive("retardation", retardation))
        self.density = float(_checks.positive("density", density))
        self.gravity = float(_checks.non_negative("gravity", gravity))
        self.substeps = _checks.positive_int("substeps", substeps)
        self.spacing = float(grid.spacing[0])
        nx, ny = grid.shape
        self.rest = rest_positions(nx, ny, self.spacing)
        self.weights = quadrature_weights(nx, ny, self.spacing)
        self.mass = self.density * self.weights["particle"][1:]  # (nx, ny), free particles
        super().__init__(
            grid,
            dt,
            scheme="explicit",
            n_channels=4,
            noise_channels=(2, 3),
            noise_gain=1.0 / self.density,
            channel_names=("displacement x", "displacement y", "velocity x", "velocity y"),
        )

    # -- lattice helpers ---------------------------------------------------------------------

    def positions(self, d: jax.Array) -> jax.Array:
        """All particle positions ``(nx + 1, ny, 2)`` from free displacements ``(2, nx, ny)``."""
        rest = jnp.asarray(self.rest, d.dtype)
        free = rest[1:] + jnp.moveaxis(d, 0, -1)
        return jnp.concatenate([rest[:1], free], axis=0)

    def velocities(self, v: jax.Array) -> jax.Array:
        """All particle velocities ``(nx + 1, ny, 2)`` (root at rest) from ``(2, nx, ny)``."""
        v = jnp.moveaxis(v, 0, -1)
        return jnp.concatenate([jnp.zeros_like(v[:1]), v], axis=0)

    def forces(self, d, v, rest_horizontal=None, rest_vertical=None, damping=True):
        """Internal forces on the free particles, ``(2, nx, ny)``, for displacement ``d`` and
        velocity ``v`` (each ``(2, nx, ny)``); rest lengths default to the nominal ``l``."""
        rest_h = self.spacing if rest_horizontal is None else rest_horizontal
        rest_v = self.spacing if rest_vertical is None else rest_vertical
        weights = {k: jnp.asarray(w, d.dtype) for k, w in self.weights.items()}
        tau = self.retardation if damping else 0.0
        force = internal_forces(
            self.positions(d),
            self.velocities(v),
            rest_h,
            rest_v,
            self.spacing,
            weights,
            self.tensile,
            self.shear,
            tau,
        )
        return jnp.moveaxis(force[1:], -1, 0)

    def acceleration(self, d: jax.Array, v: jax.Array) -> jax.Array:
        """``(F_elastic + F_damping) / m + g``, ``(2, nx, ny)``."""
        accel = self.forces(d, v) / jnp.asarray(self.mass, d.dtype)
        return accel.at[1].add(-self.gravity)

    def energy(self, x: jax.Array) -> jax.Array:
        """Mechanical energy of state ``x``: kinetic + elastic + gravitational (scalar)."""
        d, v = x[:2], x[2:]
        mass = jnp.asarray(self.mass, x.dtype)
        weights = {k: jnp.asarray(w, x.dtype) for k, w in self.weights.items()}
        kinetic = 0.5 * jnp.sum(mass * v**2)
        elastic = elastic_energy(
            self.positions(d),
            self.spacing,
            self.spacing,
            self.spacing,
            weights,
            self.tensile,
            self.shear,
        )
        return kinetic + elastic + self.gravity * jnp.sum(mass * d[1])

    @property
    def frequencies(self) -> np.ndarray:
        """Angular frequencies of the undamped lattice about the rest state, ascending."""
        nx, ny = self.grid.shape
        return lattice_frequencies(nx, ny, self.spacing, self.tensile, self.shear, self.density)

    # -- AbstractSPDE ------------------------------------------------------------------------

    def linear(self, x):
        """``A Z = [v; 0]``."""
        return jnp.concatenate([x[2:], jnp.zeros_like(x[2:])])

    def nonlinear(self, t, x):
        """``F(Z) = [0; (div sigma) / rho_m + g]``."""
        return jnp.concatenate([jnp.zeros_like(x[:2]), self.acceleration(x[:2], x[2:])])

    def initial_state(self, key):
        """Straight, level and at rest (the paper's initial condition)."""
        return jnp.zeros(self.state_shape)

    def max_stable_dt(self):
        """``substeps * 2 tau / (1 + tau^2 omega_max^2)``: every mode loses energy each step."""
        tau, omega = self.retardation, float(self.frequencies[-1])
        return self.substeps * 2.0 * tau / (1.0 + (tau * omega) ** 2)

    def step(self, x, t, impulse):
        """``substeps`` symplectic Euler steps; ``impulse = dt Phi + rho^{-1/2} dW`` (force
        density x time on the velocity channels) is spread evenly over them.

        Per substep of length ``h``: ``v <- v + h a(d, v) + G impulse / substeps``, then
        ``d <- d + h v``. Shapes as :meth:`AbstractSPDE.step`.
        """
        _checks.shape("x", x.shape, self.state_shape)
        _checks.shape("impulse", impulse.shape, self.noise_shape)
        h = self.dt / self.substeps
        kick = self.noise_gain * impulse / self.substeps

        def substep(_, dv):
            d, v = dv
            v = v + h * self.acceleration(d, v) + kick
            return d + h * v, v

        d, v = jax.lax.fori_loop(0, self.substeps, substep, (x[:2], x[2:]))
        return jnp.concatenate([d, v])
