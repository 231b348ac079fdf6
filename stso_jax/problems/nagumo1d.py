"""nagumo1d — suppress the front of the Nagumo equation (paper eq. nagumo).

    h_t = eps h_xx + h (1 - h)(h - alpha) + sum_i m_i(x) u_i + rho^{-1/2} dW/dt,
    h_x(t, 0) = h_x(t, a) = 0,  h(0, x) = (1 + exp(-(x_0 - x) / sqrt(2 eps)))^{-1},

on ``[0, a] = [0, 20]`` with 64 cells (cell centres, mirror ghost cells), ``alpha = -0.5``,
``eps = 1``, ``x_0 = 2``, up to ``T = 3.5`` (the paper's values). Diffusion implicit, reaction
explicit (:class:`~stso_jax.spde.nagumo.NagumoEquation`). Uncontrolled, ``h_0`` is the exact
travelling front: it invades the unstable state ``h = 0`` at ``c = sqrt(2 eps)(1/2 - alpha)
= sqrt 2``, from ``x = 2`` to ``x ~ 7`` by ``T``. Cost
``J = sum_n sum_j kappa h_n(j)^2 1_S(j) dV dt`` on ``S = [0.2a, a]`` (keep ``h ~ 0`` right of
``x = 4``). Four Gaussian actuators start uniformly in ``[0.4a, 0.6a] = [8, 12]``, ahead of the
front; the policy is a 64-64 ReLU MLP.

Parameter choices the paper leaves open:

* Shared with heat1d: 64 nodes (the paper's), four actuators of initial width ``0.05 a`` (the
  paper gives no count or width; heat1d's choice, kept so that the problems compare), a
  64-64 ReLU MLP (the paper's two hidden layers, Xavier initialisation).
* ``S = [0.2a, a]``: the front enters it at ``t ~ 1.4``, so the uncontrolled cost is mostly the
  front (about 2.0 per unit ``kappa``), not noise.
* ``rho = 1000``: ``h = 0`` is unstable (growth rate ``-alpha = 0.5``), so noise grows on the
  whole domain; at ``rho = 1`` the linearised variance at ``T`` is about 4.6 and the noise
  nucleates both stable phases everywhere (no front left to suppress). At ``rho = 1000`` noise
  adds about 4 % to the uncontrolled cost.
* ``dt = 0.05``: the reaction rates are at most ``max|f'| = 1.5``; the front speed error of the
  semi-implicit step is about ``0.16 dt`` relative (measured, see ``tests/test_nagumo.py``),
  i.e. 0.8 %.
* ``kappa = 100``, ``gain = 2``: holding the front needs a sink of order ``max f = 0.27`` to 1
  over its width (~3), so ``|u| ~ 1`` and a control energy ``P / 2 ~ 1``, small beside the
  uncontrolled ``J ~ 200``.
* training (``train_defaults``): a position learning rate of 0.1 (a third of a cell per step
  at most; the leftmost actuator travels from ~8 to ~4), with the library's default ``direct``
  estimator. At ``rho = 1000`` the Gibbs weights collapse (effective sample size 1), and the
  pathwise estimator reduces to the gradient of the single best rollout, and trains less far
  than ``direct`` (``docs/results.md`` §5).
"""

from __future__ import annotations

import dataclasses

import stso_jax as stso
from stso_jax import _checks
from stso_jax.problems.common import LineTask, check_interval
from stso_jax.problems.registry import register_problem


@dataclasses.dataclass(frozen=True)
class Nagumo1DConfig(LineTask):
    """Physical and task parameters of nagumo1d (region bounds as fractions of ``a``).

    Attributes:
        n_points: grid cells (>= 4).
        length: domain length ``a`` (> 0).
        diffusivity: ``eps`` (> 0).
        alpha: the unstable middle zero of the cubic (finite).
        front_position: ``x_0``, where ``h_0 = 1/2``, in length units, inside ``[0, a]``.
        region: ``(start, end)`` of the suppressed region ``S``, fractions of ``a``.
    """

    length: float = 20.0
    diffusivity: float = 1.0
    alpha: float = -0.5
    front_position: float = 2.0
    region: tuple[float, float] = (0.2, 1.0)
    horizon: float = 3.5
    dt: float = 0.05
    rho: float = 1000.0
    kappa: float = 100.0
    actuator_gain: float = 2.0

    def __post_init__(self):
        super().__post_init__()
        _checks.positive("diffusivity", self.diffusivity)
        _checks.finite("alpha", self.alpha)
        if not _checks.is_real(self.front_position) or not (
            0.0 <= self.front_position <= self.length
        ):
            raise ValueError(
                f"front_position must be in [0, length={self.length}], got {self.front_position!r}"
            )
        check_interval("region", self.region)


@register_problem(
    "nagumo1d",
    description="1D stochastic Nagumo equation, zero-flux ends: stop the front invading h = 0 "
    "on the right",
    train_defaults={"iterations": 400, "rollouts": 100, "position_lr": 0.1},
)
def build(config: Nagumo1DConfig) -> stso.Problem:
    """The nagumo1d :class:`~stso_jax.problem.Problem` for ``config``."""
    a = config.length
    grid = stso.Grid1D(config.n_points, a, "neumann")
    front = stso.spde.nagumo.travelling_wave(
        grid.x,
        0.0,
        diffusivity=config.diffusivity,
        alpha=config.alpha,
        position=config.front_position,
    )
    spde = stso.NagumoEquation(
        grid, config.dt, diffusivity=config.diffusivity, alpha=config.alpha, initial=front
    )
    low, high = config.region
    cost = stso.region_tracking_cost(grid, [((low * a, high * a), 0.0)], kappa=config.kappa)
    return config.line_problem(grid, spde, cost, name="nagumo1d")
