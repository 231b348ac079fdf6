"""The stochastic Kuramoto–Sivashinsky equation on a periodic line.

    du = (-u_xx - nu u_xxxx - u u_x) dt + Phi dt + rho^{-1/2} dW,    periodic on [0, L),

the standard model of spatiotemporal chaos in flame fronts and thin films. In Fourier mode
``q = 2 pi k / L`` the linear part has the eigenvalue ``q^2 - nu q^4``: long waves
(``q < 1 / sqrt(nu)``) grow, short ones decay fast, and the advection ``u u_x`` moves energy
between them. With ``nu = 1``, ``L = 22`` has three unstable wavenumber pairs (growth rates
0.075, 0.22, 0.19 at ``k = 1, 2, 3``) and a chaotic attractor of low dimension.

Discretisation: ``u_xx`` and ``u_xxxx`` are the periodic second and fourth differences
(:func:`~stso_jax.operators.fourth_derivative`), both diagonal in the real Fourier basis, so
the linear part is taken exactly by the exponential schemes; ``u u_x = (u^2 / 2)_x`` by the
central difference of ``u^2 / 2``, explicit. The central difference of a periodic field sums
to zero, so the spatial mean is changed only by the impulse (``sum_j u_j dx`` is kept
exactly without control and noise).

Limits: ETDRK2 (the default) is stable on the attractor of ``L = 22`` with 64 nodes for
``dt = 0.05 .. 0.25`` (tests/test_schemes.py), ETD1 below about 0.2; the explicit limit of
the fourth difference is ``dt <= dx^4 / (8 nu)`` (1.7e-3 there). The semi-implicit step works too
(``scheme="semi_implicit"``) but damps the unstable modes less faithfully at large ``dt``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax import _checks
from stso_jax.grid import Grid, check_grid
from stso_jax.operators import derivative, fourth_derivative, laplacian
from stso_jax.spde.base import AbstractSPDE, parse_initial

#: the longest burn-in of the attractor starts, in steps (the default: 100 / 0.05 = 2000)
MAX_BURN_IN_STEPS = 10**6


class KuramotoSivashinsky(AbstractSPDE):
    """Stochastic Kuramoto–Sivashinsky equation ``u_t = -u_xx - nu u_xxxx - u u_x + Phi +
    rho^{-1/2} dW/dt`` on a periodic 1D grid.

    Args:
        grid: 1D periodic grid.
        dt: time step (> 0; module docstring for the stable range).
        hyperviscosity: ``nu`` (> 0), in length^4 / time.
        initial: ``u_0`` — None for zero, a field of shape ``grid.shape``, or ``key -> field``
            (e.g. a :class:`~stso_jax.spde.initial.StateBank` of attractor states).
        scheme: ``"etdrk2"`` (default), ``"etd1"``, ``"semi_implicit"`` or ``"explicit"``
            (:mod:`stso_jax.spde.base`).
    """

    def __init__(
        self,
        grid: Grid,
        dt: float,
        *,
        hyperviscosity: float = 1.0,
        initial: np.ndarray | Callable[[jax.Array], jax.Array] | None = None,
        scheme: str = "etdrk2",
    ):
        check_grid(grid, "KuramotoSivashinsky")
        if grid.ndim != 1 or grid.boundary != "periodic":
            raise ValueError(
                f"KuramotoSivashinsky needs a 1D periodic grid, got shape {grid.shape} with "
                f"boundary {grid.boundary!r}"
            )
        self.hyperviscosity = float(_checks.positive("hyperviscosity", hyperviscosity))
        self.initial = parse_initial(initial, grid.shape)
        super().__init__(grid, dt, scheme=scheme)

    def linear(self, x):
        u = x[0]
        return (-laplacian(u, self.grid) - self.hyperviscosity * fourth_derivative(u, self.grid))[
            None
        ]

    def nonlinear(self, t, x):
        return -0.5 * derivative(x[0] ** 2, self.grid)[None]

    def max_stable_dt(self):
        return self.grid.dx**4 / (8 * self.hyperviscosity)


def attractor_states(
    grid: Grid,
    dt: float,
    *,
    count: int,
    burn_in: float,
    hyperviscosity: float = 1.0,
    seed: int = 0,
) -> np.ndarray:
    """``(count, n)`` float64 states on the chaotic attractor: the ends of ``count`` independent
    noise-free ETDRK2 trajectories of length ``burn_in``, each from its own random smooth start
    ``u_0 = 0.3 sum_{k=1..4} (a_k cos(2 pi k x / L) + b_k sin(2 pi k x / L))``, ``a_k, b_k``
    standard normal from NumPy's generator of ``seed``. Independent trajectories give
    independent samples of the attractor; one trajectory would give correlated ones, and a
    symmetric start can linger for hundreds of time units near one of the equation's unstable
    equilibria instead. Integrated in float64, so the states are the same on every run of one
    machine.

    Args:
        grid: 1D periodic grid.
        dt: the ETDRK2 step (> 0).
        count: number of states (>= 1).
        burn_in: time each trajectory runs (> 0), a whole number of steps (rounded).
        hyperviscosity: ``nu``.
        seed: seed of the starts (an integer >= 0).
    """
    _checks.positive_int("count", count)
    _checks.positive("burn_in", burn_in)
    if burn_in / dt > MAX_BURN_IN_STEPS:  # an overflow, or hours of integration to start
        raise ValueError(
            f"burn_in must be at most {MAX_BURN_IN_STEPS * dt:g} ({MAX_BURN_IN_STEPS} steps of "
            f"dt = {dt:g}), got {burn_in:g}"
        )
    _checks.positive_int("seed", seed, minimum=0)
    return _attractor_states(
        grid, float(dt), count, float(burn_in), float(hyperviscosity), seed
    ).copy()


@functools.lru_cache(maxsize=8)
def _attractor_states(grid, dt, count, burn_in, hyperviscosity, seed) -> np.ndarray:
    # kept for the next problem built with the same arguments (seconds of burn-in otherwise)
    rng = np.random.default_rng(seed)
    waves = np.arange(1, 5)[:, None] * (2 * np.pi * grid.x / grid.lengths[0])[None]
    a, b = rng.standard_normal((2, count, 4))
    starts = 0.3 * (a @ np.cos(waves) + b @ np.sin(waves))
    steps = max(1, round(burn_in / dt))
    with jax.enable_x64(True):
        spde = KuramotoSivashinsky(grid, dt, hyperviscosity=hyperviscosity, scheme="etdrk2")

        def end(u):
            def step(x, n):  # noise-free: a zero impulse
                return spde.step(x, n * dt, jnp.zeros(spde.noise_shape, x.dtype)), None

            return jax.lax.scan(step, u[None], jnp.arange(steps))[0]

        ends = jax.jit(jax.vmap(end))
        return np.asarray(ends(jnp.asarray(starts))[:, 0], dtype=np.float64)
