"""allen_cahn1d — write a two-domain phase pattern into a bistable ring and hold it.

    u_t = eps u_xx + u - u^3 + sum_i m_i(x) u_i + rho^{-1/2} dW/dt,  periodic on [0, L),
    u(0, x) = -1,

on ``L = 1`` with 64 nodes, semi-implicit Euler–Maruyama with ``dt = 0.02`` up to ``T = 3``
(:class:`~stso_jax.spde.allen_cahn.AllenCahnEquation`). Cost
``J = kappa sum_n sum_j (u_n(j) - u*(j))^2 dV dt`` on the whole ring with ``u* = +1`` on
``[0.2, 0.3] L`` and ``[0.6, 0.75] L`` and ``u* = -1`` elsewhere: switch two domains of
different widths to the other phase. Eight Gaussian actuators start uniformly over the ring;
the policy is a 64-64 ReLU MLP.

Parameter choices:

* ``eps = 1e-3``: walls ``tanh(x / sqrt(2 eps))`` of width 0.045 (three nodes). A written
  domain is held by the bistability (the walls of the narrower one attract each other at
  ``~ exp(-sqrt 2 d / sqrt eps) = 0.01``), so the task is to switch fast and place the walls
  where the target has them; even a perfect pattern keeps the walls' cost
  (``4 x 0.035 kappa = 1.4`` per unit time against the uncontrolled 10.4).
* eight actuators: with four, drawn uniformly, a seed often has none within a footprint's reach
  of one region; the gradient of a Gaussian footprint does not reach further, so that region
  was never switched (ratio 0.65 on seed 0).
* ``rho = 100``: the noise (pointwise standard deviation ~0.25 about ``u = -1`` at ``T``) does not
  nucleate the other phase within the horizon, so the uncontrolled cost is the pattern's.
* ``dt = 0.02``: the explicit reaction is stable at the phases for ``dt <= 1``; 0.02 resolves
  a switch, which takes ``~ 0.3`` at the trained forcing.
* ``kappa = 10``, ``gain = 5``: switching needs a forcing above ``2 / (3 sqrt 3) = 0.38``
  (where ``-1`` stops being a minimum), held for a fraction of a time unit.
* training: 300 updates of 64 rollouts, position learning rate 0.02 (1.3 cells per step at
  most).

Target: held-out ratio ``<= 0.20`` for the default ``stso train allen_cahn1d``
(docs/results_zoo.md).
"""

from __future__ import annotations

import dataclasses

import stso_jax as stso
from stso_jax import _checks
from stso_jax.problems.common import ZooFields, check_regions, interval_regions
from stso_jax.problems.registry import register_problem


@dataclasses.dataclass(frozen=True)
class AllenCahn1DConfig(ZooFields):
    """Physical and task parameters of allen_cahn1d (lengths as fractions of ``L``).

    Attributes:
        n_points: grid nodes (>= 8).
        length: ring length ``L`` (> 0).
        diffusivity: ``eps`` (> 0).
        regions: ``(start, end, target)`` of the ``+1`` domains to write, fractions of ``L``;
            the rest of the ring is held at ``-1``.
    """

    n_points: int = 64
    length: float = 1.0
    diffusivity: float = 1e-3
    regions: tuple[tuple[float, float, float], ...] = ((0.2, 0.3, 1.0), (0.6, 0.75, 1.0))
    horizon: float = 3.0
    dt: float = 0.02
    rho: float = 100.0
    kappa: float = 10.0
    n_actuators: int = 8
    actuator_gain: float = 5.0
    init_low: float = 0.0
    init_high: float = 1.0

    def __post_init__(self):
        super().__post_init__()
        _checks.positive_int("n_points", self.n_points, minimum=8)
        _checks.positive_fields(self, "length", "diffusivity")
        check_regions(self.regions)


@register_problem(
    "allen_cahn1d",
    description="1D stochastic Allen–Cahn equation on a ring at u = -1: write and hold +1 on "
    "two regions",
    train_defaults={"iterations": 300, "rollouts": 64, "position_lr": 0.02},
)
def build(config: AllenCahn1DConfig) -> stso.Problem:
    """The allen_cahn1d :class:`~stso_jax.problem.Problem` for ``config``."""
    L = config.length
    grid = stso.Grid1D(config.n_points, L, "periodic")
    spde = stso.spde.AllenCahnEquation(
        grid, config.dt, diffusivity=config.diffusivity, initial=-1.0 + 0.0 * grid.x
    )
    # the whole ring is tracked: -1 everywhere, overwritten by the regions' targets
    regions = [((0.0, L), -1.0)] + interval_regions(config.regions, L)
    cost = stso.region_tracking_cost(grid, regions, kappa=config.kappa)
    return config.problem(spde, cost, length=L, name="allen_cahn1d")
