"""The stochastic Nagumo equation in 1D (paper eq. nagumo).

    dh = (eps h_xx + f(h)) dt + Phi dt + rho^{-1/2} dW,    f(h) = h (1 - h) (h - alpha),

with zero-flux (Neumann) ends on a cell-centred grid in the paper. Diffusion is the standard
second difference, taken implicitly; the cubic reaction is explicit. With mirror ghost cells
the discrete Laplacian has zero column sums, so a semi-implicit step changes the discrete
integral by exactly the reaction and the impulse:
``sum_j h_{n+1}(j) dx = sum_j [h_n + dt f(h_n) + impulse_n](j) dx``.

Travelling wave. For every ``alpha`` the front
``h(t, x) = 1 / (1 + exp((x - x_0 - c t) / sqrt(2 eps)))`` with speed
``c = sqrt(2 eps) (1/2 - alpha)`` solves the equation on the line (:func:`travelling_wave`);
the paper's ``h_0 = (1 + exp(-(2 - x) / sqrt 2))^{-1}`` is this front at ``x_0 = 2``,
``eps = 1``. For ``alpha = -1/2`` the state ``h = 0`` is unstable (``f'(0) = -alpha``) and the
front invades it at ``c = sqrt(2 eps)``, which is also the linear spreading speed
``2 sqrt(-alpha eps)``.

Limits: the explicit reaction is stable at the stable states for ``dt <= 2 / L`` with
``L = max |f'|`` on ``[min(alpha, 0), max(alpha, 1)]`` (checked for both schemes); the explicit
scheme also needs ``dt <= dx^2 / (2 eps)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax import _checks
from stso_jax.grid import Grid, check_grid
from stso_jax.operators import laplacian
from stso_jax.spde.base import AbstractSPDE, parse_initial


def wave_speed(diffusivity: float, alpha: float) -> float:
    """``c = sqrt(2 eps) (1/2 - alpha)``, the speed of the travelling front (length / time)."""
    return math.sqrt(2 * diffusivity) * (0.5 - alpha)


def travelling_wave(x, t, *, diffusivity: float, alpha: float, position: float):
    """The exact front ``1 / (1 + exp((x - position - c t) / sqrt(2 eps)))`` (numpy or jnp)."""
    xp = np if isinstance(x, np.ndarray | float) else jnp
    z = (x - position - wave_speed(diffusivity, alpha) * t) / math.sqrt(2 * diffusivity)
    return 0.5 * (1.0 - xp.tanh(0.5 * z))


def reaction_lipschitz(alpha: float) -> float:
    """``max |f'(h)|`` over ``[min(alpha, 0), max(alpha, 1)]``.

    ``f'(h) = -3 h^2 + 2 (1 + alpha) h - alpha`` is a concave parabola, so the maximum of its
    modulus sits at an end of the interval or at the vertex ``h = (1 + alpha) / 3``.
    """
    low, high = min(alpha, 0.0), max(alpha, 1.0)
    candidates = [low, high]
    vertex = (1 + alpha) / 3  # where f'' = 0
    if low <= vertex <= high:
        candidates.append(vertex)
    return max(abs(-3 * h**2 + 2 * (1 + alpha) * h - alpha) for h in candidates)


class NagumoEquation(AbstractSPDE):
    """Stochastic Nagumo equation ``h_t = eps h_xx + h (1-h)(h-alpha) + Phi + rho^{-1/2} dW/dt``.

    Args:
        grid: 1D grid of any boundary kind (the Laplacian takes no boundary values); the paper
            uses ``boundary="neumann"`` (zero flux).
        dt: time step (> 0), ``<= 2 / reaction_lipschitz(alpha)``.
        diffusivity: ``eps`` (> 0), in length^2 / time.
        alpha: the middle zero of the cubic (a finite number); ``alpha < 1/2`` makes the
            ``h = 1`` phase invade.
        initial: ``h_0`` — None for zero, a field of shape ``grid.shape``, or ``key -> field``.
        scheme: ``"semi_implicit"`` (diffusion implicit, reaction explicit), ``"explicit"``,
            ``"etd1"`` or ``"etdrk2"`` (:mod:`stso_jax.spde.base`).
    """

    def __init__(
        self,
        grid: Grid,
        dt: float,
        *,
        diffusivity: float = 1.0,
        alpha: float = -0.5,
        initial: np.ndarray | Callable[[jax.Array], jax.Array] | None = None,
        scheme: str = "semi_implicit",
    ):
        check_grid(grid, "NagumoEquation", ndim=1)
        self.diffusivity = float(_checks.positive("diffusivity", diffusivity))
        self.alpha = float(_checks.finite("alpha", alpha))
        reason = f"2 / max|f'| (stability of the explicit reaction for alpha={self.alpha})"
        _checks.dt_limit(dt, 2.0 / reaction_lipschitz(self.alpha), reason)
        self.initial = parse_initial(initial, grid.shape)
        super().__init__(grid, dt, scheme=scheme)

    def reaction(self, h: jax.Array) -> jax.Array:
        """``f(h) = h (1 - h) (h - alpha)``, pointwise."""
        return h * (1.0 - h) * (h - self.alpha)

    def linear(self, x):
        return self.diffusivity * laplacian(x[0], self.grid)[None]

    def nonlinear(self, t, x):
        return self.reaction(x)

    def max_stable_dt(self):
        return min(self.grid.dx**2 / (2 * self.diffusivity), 2.0 / reaction_lipschitz(self.alpha))
