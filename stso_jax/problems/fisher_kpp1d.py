"""fisher_kpp1d — clear a corridor in a population at carrying capacity and keep it empty.

    u_t = D u_xx + r u (1 - u) + sum_i m_i(x) u_i + rho^{-1/2} dW/dt,  periodic on [0, L),
    u(0, x) = 1,

on ``L = 20`` with 64 nodes, semi-implicit Euler–Maruyama with ``dt = 0.05`` up to ``T = 5``
(:class:`~stso_jax.spde.fisher_kpp.FisherKPPEquation`, whose reaction is continued linearly
below ``u = 0``). Cost ``J = kappa sum_n sum_j u_n(j)^2 1_S(j) dV dt`` on the corridor
``S = [0.4, 0.6] L``: a firebreak or a pest-free zone, which the population re-invades from
both sides at the Fisher speed ``2 sqrt(r D) = 2`` as soon as the control lets go. Four
Gaussian actuators start uniformly in ``[0.3, 0.7] L``; the policy is a 64-64 ReLU MLP.

Parameter choices:

* ``D = r = 1``: fronts of width ``sqrt(D / r) = 1`` (three nodes) and speed 2, so an empty
  corridor of width 4 would be refilled within a time unit; holding it takes a removal of
  about ``r / 4`` at the fronts' leading edges.
* ``rho = 1000``: ``u = 0`` is unstable at rate ``r``; in the held corridor the noise is
  amplified until the controller catches it, and at the carrying capacity outside it is damped
  at rate ``r``.
* ``kappa = 10``, ``gain = 1``: the uncontrolled ``J`` is about 200, the trained removal
  ``|u| ~ 0.5``. The control pushes the corridor below 0, where the SPDE continues the
  reaction by its linearisation (:mod:`stso_jax.spde.fisher_kpp`); the logistic term itself
  would blow up there in finite time.
* initial box ``[0.3, 0.7] L``: the actuators start within a footprint's reach of the
  corridor (on the whole ring a seed may have none there, and no gradient brings one).
* training: 300 updates of 64 rollouts, position learning rate 0.05 (a sixth of a cell per
  step).

Target: held-out ratio ``<= 0.05`` for the default ``stso train fisher_kpp1d``
(docs/results_zoo.md).
"""

from __future__ import annotations

import dataclasses

import stso_jax as stso
from stso_jax import _checks
from stso_jax.problems.common import ZooFields, check_interval
from stso_jax.problems.registry import register_problem


@dataclasses.dataclass(frozen=True)
class FisherKPP1DConfig(ZooFields):
    """Physical and task parameters of fisher_kpp1d (lengths as fractions of ``L``).

    Attributes:
        n_points: grid nodes (>= 8).
        length: ring length ``L`` (> 0).
        diffusivity: ``D`` (> 0).
        rate: growth rate ``r`` (> 0).
        corridor: ``(start, end)`` of the region to keep empty, fractions of ``L``.
    """

    n_points: int = 64
    length: float = 20.0
    diffusivity: float = 1.0
    rate: float = 1.0
    corridor: tuple[float, float] = (0.4, 0.6)
    horizon: float = 5.0
    dt: float = 0.05
    rho: float = 1000.0
    kappa: float = 10.0
    actuator_gain: float = 1.0
    init_low: float = 0.3
    init_high: float = 0.7

    def __post_init__(self):
        super().__post_init__()
        _checks.positive_int("n_points", self.n_points, minimum=8)
        _checks.positive_fields(self, "length", "diffusivity", "rate")
        check_interval("corridor", self.corridor)


@register_problem(
    "fisher_kpp1d",
    description="1D stochastic Fisher–KPP equation on a ring at carrying capacity: clear a "
    "corridor and keep it empty",
    train_defaults={"iterations": 300, "rollouts": 64, "position_lr": 0.05},
)
def build(config: FisherKPP1DConfig) -> stso.Problem:
    """The fisher_kpp1d :class:`~stso_jax.problem.Problem` for ``config``."""
    L = config.length
    grid = stso.Grid1D(config.n_points, L, "periodic")
    spde = stso.spde.FisherKPPEquation(
        grid,
        config.dt,
        diffusivity=config.diffusivity,
        rate=config.rate,
        initial=1.0 + 0.0 * grid.x,
    )
    low, high = config.corridor
    cost = stso.region_tracking_cost(grid, [((low * L, high * L), 0.0)], kappa=config.kappa)
    return config.problem(spde, cost, length=L, name="fisher_kpp1d")
