"""burgers1d — velocity reaching on the viscous Burgers equation (paper supplement, eq.
supeq:BurgersSPDE).

    h_t = eps h_xx - h h_x + sum_i m_i(x) u_i + rho^{-1/2} dW/dt,
    h(t, 0) = h(t, a) = 1,  h(0, x) = 0 in the interior,

on ``[0, a]`` with 64 interior nodes (Dirichlet vertices; the boundary value is exact), up to
``T = 1``. Diffusion implicit, advection explicit in conservative central-flux form
(:class:`~stso_jax.spde.burgers.BurgersEquation`: second order, and the integral of ``h``
changes only through the boundary fluxes). Cost
``J = sum_n sum_j kappa (h_n(j) - h_des(j))^2 1_S(j) dV dt`` with ``h_des = 2`` on a central
region ``[0.45a, 0.55a]`` and on ``[0.75a, 0.85a]`` toward the right end. Four Gaussian
actuators start uniformly in ``[0.4a, 0.6a]``; the policy is a 64-64 ReLU MLP.

Parameter choices the paper leaves open:

* Shared with heat1d: 64 nodes (the paper's), four actuators of initial width ``0.05 a`` (the
  paper gives no count or width; heat1d's choice, kept so that the problems compare), a
  64-64 ReLU MLP (the paper's two hidden layers, Xavier initialisation).
* ``eps = 0.1``: advection-dominated (Péclet number ``U a / eps = 20`` at ``|h| ~ 2``) but with
  a resolved boundary layer at the right end (width ``eps / U ~ 0.05 = 3 dx``); flow carries
  forcing rightward, so actuators pay off upstream of the regions.
* ``max_speed = 3`` (targets 2 plus noise), ``dt = 0.005``: CFL number ``dt U / dx = 0.98``
  and ``dt U^2 = 0.045 <= 2 eps = 0.2``; cell Péclet ``U dx / 2 eps = 0.23``.
* ``rho = 10``: at ``rho = 1`` the stationary noise standard deviation of ``h`` at the centre
  is about ``sqrt(a^2 / (8 eps rho)) = 1.1``, larger than the targets; ``rho = 10`` gives 0.35,
  so the task is reaching, not noise rejection.
* ``kappa = 100``, ``gain = 10``: the trained controls are ``|u| ~ 4`` on average (advection
  carries the forcing downstream, so little is needed). With ``gain = 40`` (heat1d's) a fresh
  Xavier MLP's positive feedback drives ``|h|`` past 10 within the horizon, beyond the
  explicit advection's CFL limit, and the rollout overflows.
"""

from __future__ import annotations

import dataclasses

import stso_jax as stso
from stso_jax import _checks
from stso_jax.problems.common import LineTask, check_regions, interval_regions
from stso_jax.problems.registry import register_problem


@dataclasses.dataclass(frozen=True)
class Burgers1DConfig(LineTask):
    """Physical and task parameters of burgers1d (lengths in units of the domain length ``a``).

    Attributes:
        n_points: interior grid nodes (>= 4).
        length: domain length ``a`` (> 0).
        viscosity: ``eps`` (> 0).
        boundary_value: ``h`` at both ends (finite).
        max_speed: bound on ``|h|`` for the CFL and Péclet checks (> 0).
        regions: ``(start, end, target)`` triples, start/end as fractions of ``a``.
    """

    viscosity: float = 0.1
    boundary_value: float = 1.0
    max_speed: float = 3.0
    regions: tuple[tuple[float, float, float], ...] = ((0.45, 0.55, 2.0), (0.75, 0.85, 2.0))
    dt: float = 0.005
    rho: float = 10.0
    kappa: float = 100.0

    def __post_init__(self):
        super().__post_init__()
        _checks.positive_fields(self, "viscosity", "max_speed")
        _checks.finite("boundary_value", self.boundary_value)
        check_regions(self.regions)


@register_problem(
    "burgers1d",
    description="1D stochastic viscous Burgers equation, h = 1 at both ends: reach h = 2 on a "
    "central and a right region",
    train_defaults={"iterations": 400, "rollouts": 100},
)
def build(config: Burgers1DConfig) -> stso.Problem:
    """The burgers1d :class:`~stso_jax.problem.Problem` for ``config``."""
    a = config.length
    grid = stso.Grid1D(config.n_points, a, "dirichlet")
    spde = stso.BurgersEquation(
        grid,
        config.dt,
        viscosity=config.viscosity,
        boundary_values=config.boundary_value,
        max_speed=config.max_speed,
    )
    cost = stso.region_tracking_cost(grid, interval_regions(config.regions, a), kappa=config.kappa)
    return config.line_problem(grid, spde, cost, name="burgers1d")
