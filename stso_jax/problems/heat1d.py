"""heat1d — raise the temperature of a rod on two regions (paper §7, first experiment).

    h_t = eps h_xx + sum_i m_i(x) u_i + rho^{-1/2} dW/dt,  h(t, 0) = h(t, a) = 0,  h(0, x) = 0,

on ``[0, a]`` with 64 interior nodes, semi-implicit Euler–Maruyama with ``dt = 0.01`` up to
``T = 1``. Cost ``J = sum_n sum_j kappa (h_n(j) - h_des(j))^2 1_S(j) dV dt`` with
``h_des = 1`` on ``S = [0.2a, 0.3a] U [0.7a, 0.8a]``. Four Gaussian actuators start uniformly in
``[0.4a, 0.6a]``; the policy is a 64-64 ReLU MLP.

Parameter choices the paper leaves open: ``eps = 1`` (diffusion reaches the walls within the
horizon, so holding h = 1 needs sustained forcing of order |u| ~ 40 with width 0.05 footprints,
hence ``gain = 40``); ``kappa = 1000`` and ``rho = 1`` measured (docs/results.md).
"""

from __future__ import annotations

import dataclasses

import stso_jax as stso
from stso_jax import _checks
from stso_jax.problems.common import LineTask, check_regions, interval_regions
from stso_jax.problems.registry import register_problem

SOLVERS = ("auto", "dense", "spectral")


@dataclasses.dataclass(frozen=True)
class Heat1DConfig(LineTask):
    """Physical and task parameters of heat1d (lengths in units of the rod length ``a``).

    Attributes:
        n_points: interior grid nodes (>= 4).
        length: rod length ``a`` (> 0).
        diffusivity: ``eps`` (> 0), length^2 / time.
        regions: ``(start, end, target)`` triples, start/end as fractions of ``a``.
        solver: implicit solve, ``"auto"`` (the dense inverse below
            :data:`~stso_jax.solvers.MODAL_SPECTRAL_MIN_NODES_1D` nodes, so at the default 64;
            from there on the sine-transform solve, whose rollouts step in the sine basis;
            docs/benchmarks.md), ``"dense"`` or ``"spectral"``.
    """

    diffusivity: float = 1.0
    regions: tuple[tuple[float, float, float], ...] = ((0.2, 0.3, 1.0), (0.7, 0.8, 1.0))
    actuator_gain: float = 40.0
    solver: str = "auto"

    def __post_init__(self):
        super().__post_init__()
        _checks.positive("diffusivity", self.diffusivity)
        check_regions(self.regions)
        _checks.one_of("solver", self.solver, SOLVERS)


@register_problem(
    "heat1d",
    description="1D stochastic heat equation: raise the temperature to 1 on two regions (paper §7)",
    train_defaults={"iterations": 400, "rollouts": 200},
)
def build(config: Heat1DConfig) -> stso.Problem:
    """The heat1d :class:`~stso_jax.problem.Problem` for ``config``."""
    a = config.length
    grid = stso.Grid1D(config.n_points, a, "dirichlet")
    spde = stso.HeatEquation(grid, config.dt, diffusivity=config.diffusivity, solver=config.solver)
    cost = stso.region_tracking_cost(grid, interval_regions(config.regions, a), kappa=config.kappa)
    return config.line_problem(grid, spde, cost, name="heat1d")
