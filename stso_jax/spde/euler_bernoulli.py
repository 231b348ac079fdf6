"""The stochastic Euler–Bernoulli beam with Kelvin–Voigt and viscous damping (paper eq. EB_SPDE).

    y_tt + (y_xx + C_d y_xxt)_xx + mu y_t = Phi + rho^{-1/2} dW/dt,
    y = 0 and y_xx + C_d y_xxt = 0 at both ends (simply supported),

as a first-order system in the state ``X = (y, v)``, ``v = y_t`` (paper eq. EB_matrix_form):

    d [y; v] = [[0, I], [-A_0, -C_d A_0 - mu I]] [y; v] dt + [0; I] (Phi dt + rho^{-1/2} dW),

so control and noise are forces on the velocity channel (``noise_channels = (1,)``). ``A_0`` is
:func:`~stso_jax.operators.biharmonic_simply_supported` on a Dirichlet grid (interior vertices;
``y = 0`` and ``y_xx = 0`` make the ghost values odd reflections, so ``A_0 = L^2`` with ``L`` the
Dirichlet second difference). ``A_0`` and ``I`` share the sine eigenvectors, so each mode
``sin(k pi x / a)`` is a damped oscillator

    y_k'' + (C_d lam_k + mu) y_k' + lam_k y_k = force_k,
    lam_k = ((4 / dx^2) sin^2(k pi dx / (2 a)))^2  ->  (k pi / a)^4,

with undamped angular frequency ``sqrt(lam_k)  ->  (k pi / a)^2``.

On a periodic grid (a beam with periodic ends, e.g. one period of an infinitely long beam on
supports repeating with period ``a``) ``A_0`` is the periodic
:func:`~stso_jax.operators.fourth_derivative`, with eigenvalues
``((4 / dx^2) sin^2(pi f dx / a))^2  ->  (2 pi f / a)^4`` for the Fourier modes of frequency
``f``; the rigid modes ``f = 0`` (translation) are undamped by ``C_d``.

Schemes (all advance the coupled ``(y, v)`` system as one linear map, precomputed in float64):

* ``"semi_implicit"`` — backward Euler, ``X_{n+1} = (I - dt A)^{-1} (X_n + G impulse_n)``;
  unconditionally stable, but it damps an undamped mode of frequency ``omega`` at the
  numerical rate ``log(1 + omega^2 dt^2) / (2 dt) ~ omega^2 dt / 2`` (0.49 per unit time for
  ``omega = pi^2``, ``dt = 0.01``; 29 for ``omega = 9 pi^2``).
* ``"exponential"`` — the exact propagator, ``X_{n+1} = e^{A dt} (X_n + G impulse_n)``
  (exponential Euler for a linear SPDE; Lord, Powell & Shardlow 2014, ch. 10): no numerical
  damping or phase error at any ``dt``, stiff Kelvin–Voigt modes still decay (unlike
  Crank–Nicolson, whose multiplier tends to -1 for them), and the same one matrix-vector
  product per step. The map from ``impulse_n`` to ``X_{n+1}`` is affine and injective, so the
  discrete Girsanov identity is exact as for the other schemes.
* ``"explicit"`` — forward Euler, stable iff ``|1 + dt s| <= 1`` for every eigenvalue ``s`` of
  ``A``, i.e. ``dt <= min_s (-2 Re s / |s|^2)``; never stable without damping.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from stso_jax import _checks
from stso_jax.grid import Grid, check_grid
from stso_jax.operators import (
    biharmonic_simply_supported,
    fourth_derivative,
    second_difference_matrix,
)
from stso_jax.solvers import DenseLinearMap
from stso_jax.spde.base import AbstractSPDE, parse_initial

BEAM_SCHEMES = ("semi_implicit", "exponential", "explicit")


class EulerBernoulliBeam(AbstractSPDE):
    """Simply supported stochastic Euler–Bernoulli beam, state ``(y, v)`` of shape ``(2, n)``.

    Args:
        grid: 1D Dirichlet grid (interior vertices; the supports are the end vertices), or a
            1D periodic grid (module docstring).
        dt: time step (> 0).
        kelvin_voigt: ``C_d >= 0``, Kelvin–Voigt (strain-rate) damping, in time units.
        viscous_damping: ``mu >= 0``, viscous damping rate, in 1 / time.
        initial: ``X_0 = (y_0, v_0)`` — None for rest, an array of shape ``(2, n)``, or
            ``key -> array``.
        scheme: ``"semi_implicit"``, ``"exponential"`` or ``"explicit"`` (module docstring).
    """

    def __init__(
        self,
        grid: Grid,
        dt: float,
        *,
        kelvin_voigt: float = 0.0,
        viscous_damping: float = 0.0,
        initial: np.ndarray | Callable[[jax.Array], jax.Array] | None = None,
        scheme: str = "semi_implicit",
    ):
        check_grid(grid, "EulerBernoulliBeam")
        if grid.ndim != 1 or grid.boundary not in ("dirichlet", "periodic"):
            raise ValueError(
                "EulerBernoulliBeam needs a 1D grid with boundary='dirichlet' (simply supported "
                "ends on the end vertices) or 'periodic', got shape "
                f"{grid.shape}, boundary {grid.boundary!r}"
            )
        self.kelvin_voigt = float(_checks.non_negative("kelvin_voigt", kelvin_voigt))
        self.viscous_damping = float(_checks.non_negative("viscous_damping", viscous_damping))
        _checks.one_of("scheme", scheme, BEAM_SCHEMES)
        # A_0 = L^2 as a NumPy matrix (no XLA compilation before the explicit-dt check); it is
        # the matrix of biharmonic_simply_supported, which linear() applies.
        n, dx = grid.shape[0], grid.dx
        if grid.boundary == "dirichlet":
            second = (np.eye(n, k=1) + np.eye(n, k=-1) - 2 * np.eye(n)) / dx**2
        else:
            second = second_difference_matrix(grid)
        self.stiffness_eigenvalues, self.modes = np.linalg.eigh(second @ second)
        self.initial = parse_initial(initial, (2, *grid.shape))
        super().__init__(
            grid,
            dt,
            scheme=scheme,
            n_channels=2,
            noise_channels=(1,),
            channel_names=("deflection y", "velocity y_t"),
        )

    def stiffness(self, y: jax.Array) -> jax.Array:
        """``A_0 y = y_xxxx`` with simply supported (or periodic) ends; ``y`` of grid shape."""
        if self.grid.boundary == "periodic":
            return fourth_derivative(y, self.grid)
        return biharmonic_simply_supported(y, self.grid)

    def linear(self, x):
        y, v = x[0], x[1]
        force = -self.stiffness(y + self.kelvin_voigt * v) - self.viscous_damping * v
        return jnp.stack([v, force])

    def modal_blocks(self) -> np.ndarray:
        """``B_k = [[0, 1], [-lam_k, -(C_d lam_k + mu)]]`` per eigenmode of ``A_0``: ``(n, 2, 2)``.

        Mode ``k`` of ``A`` (the ``k``-th column of :attr:`modes` in both channels) evolves by
        ``B_k``; :attr:`stiffness_eigenvalues` holds the ``lam_k`` in ascending order.
        """
        lam = self.stiffness_eigenvalues
        blocks = np.zeros((lam.size, 2, 2))
        blocks[:, 0, 1] = 1.0
        blocks[:, 1, 0] = -lam
        blocks[:, 1, 1] = -(self.kelvin_voigt * lam + self.viscous_damping)
        return blocks

    def propagator(self) -> np.ndarray:
        """``e^{A dt}`` as a ``(2n, 2n)`` float64 matrix, assembled mode by mode."""
        q = self.modes
        exp_blocks = scipy.linalg.expm(self.dt * self.modal_blocks())
        return np.block([[(q * exp_blocks[:, i, j]) @ q.T for j in range(2)] for i in range(2)])

    def make_exponential_map(self):
        """The exact ``e^{A dt}``, assembled mode by mode (:meth:`propagator`)."""
        return DenseLinearMap(self.propagator(), self.state_shape)

    def max_stable_dt(self):
        roots = np.linalg.eigvals(self.modal_blocks()).ravel()
        if np.any(roots.real >= 0):
            return 0.0
        return float(np.min(-2 * roots.real / np.abs(roots) ** 2))
