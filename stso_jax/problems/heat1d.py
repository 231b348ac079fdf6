"""heat1d — raise the temperature of a rod on two regions (paper §7, first experiment).

    h_t = eps h_xx + sum_i m_i(x) u_i + rho^{-1/2} dW/dt,  h(t, 0) = h(t, a) = 0,  h(0, x) = 0,

on ``[0, a]`` with 64 interior nodes, semi-implicit Euler–Maruyama with ``dt = 0.01`` up to
``T = 1``. Cost ``J = sum_n sum_j kappa (h_n(j) - h_des(j))^2 1_S(j) dV dt`` with
``h_des = 1`` on ``S = [0.2a, 0.3a] U [0.7a, 0.8a]``. Four Gaussian actuators start uniformly in
``[0.4a, 0.6a]``; the policy is a 64-64 ReLU MLP.

Parameter choices the paper leaves open: ``eps = 1`` (diffusion reaches the walls within the
horizon, so holding h = 1 needs sustained forcing of order |u| ~ 40 with width 0.05 footprints,
hence ``gain = 40``); ``kappa = 1000`` and ``rho = 1`` as measured in DESIGN.md §2.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from stso_jax import _checks
from stso_jax.actuation import GaussianActuation
from stso_jax.cost import region_tracking_cost
from stso_jax.grid import Grid1D
from stso_jax.policies import MLP
from stso_jax.problem import Problem
from stso_jax.problems.registry import register
from stso_jax.spde.heat import HeatEquation


@dataclasses.dataclass(frozen=True)
class Heat1DConfig:
    """Physical and task parameters of heat1d (lengths in units of the rod length ``a``).

    Attributes:
        n_points: interior grid nodes (>= 4).
        length: rod length ``a`` (> 0).
        diffusivity: ``eps`` (> 0).
        horizon: ``T`` (> 0), a whole number of steps.
        dt: time step (> 0).
        rho: inverse temperature (> 0).
        kappa: state cost weight (> 0).
        regions: ``(start, end, target)`` triples, start/end as fractions of ``a``.
        n_actuators: N (>= 1).
        actuator_width: initial Gaussian width, fraction of ``a`` (> 0).
        actuator_gain: scale on the policy output (> 0).
        init_low, init_high: initial positions uniform in ``[init_low a, init_high a]``.
        hidden: MLP hidden widths.
        use_time: give the policy ``t / T`` as an extra input.
        solver: implicit solve, ``"auto"`` (the dense inverse below
            :data:`~stso_jax.solvers.MODAL_SPECTRAL_MIN_NODES_1D` nodes, so at the default
            64; from there on the sine-transform solve, whose rollouts step in the sine basis;
            docs/benchmarks.md), ``"dense"`` or ``"spectral"``.
    """

    # runs written before a field existed were made with these values (RunConfig.from_dict)
    LEGACY_VALUES: ClassVar[dict] = {"solver": "dense"}

    n_points: int = 64
    length: float = 1.0
    diffusivity: float = 1.0
    horizon: float = 1.0
    dt: float = 0.01
    rho: float = 1.0
    kappa: float = 1000.0
    regions: tuple[tuple[float, float, float], ...] = ((0.2, 0.3, 1.0), (0.7, 0.8, 1.0))
    n_actuators: int = 4
    actuator_width: float = 0.05
    actuator_gain: float = 40.0
    init_low: float = 0.4
    init_high: float = 0.6
    hidden: tuple[int, ...] = (64, 64)
    use_time: bool = False
    solver: str = "auto"

    def __post_init__(self):
        _checks.positive_int("n_points", self.n_points, minimum=4)
        for name in (
            "length",
            "diffusivity",
            "horizon",
            "dt",
            "rho",
            "kappa",
            "actuator_width",
            "actuator_gain",
        ):
            _checks.positive(name, getattr(self, name))
        _checks.positive_int("n_actuators", self.n_actuators)
        _checks.init_box(self.init_low, self.init_high)
        if not self.regions:
            raise ValueError("regions must hold at least one (start, end, target) triple")
        for region in self.regions:
            if len(region) != 3 or not 0.0 <= region[0] <= region[1] <= 1.0:
                raise ValueError(
                    f"regions must be (start, end, target) with 0 <= start <= end <= 1, "
                    f"got {region!r}"
                )
        for width in self.hidden:
            _checks.positive_int("hidden", width)
        _checks.one_of("solver", self.solver, ("auto", "dense", "spectral"))


def build(config: Heat1DConfig) -> Problem:
    """The heat1d :class:`~stso_jax.problem.Problem` for ``config``."""
    a = config.length
    grid = Grid1D(config.n_points, a, "dirichlet")
    spde = HeatEquation(grid, config.dt, diffusivity=config.diffusivity, solver=config.solver)
    regions = [((lo * a, hi * a), target) for lo, hi, target in config.regions]
    cost = region_tracking_cost(grid, regions, kappa=config.kappa)
    actuation = GaussianActuation(
        grid,
        config.n_actuators,
        gain=config.actuator_gain,
        width=config.actuator_width * a,
        init_low=config.init_low,
        init_high=config.init_high,
    )
    policy = MLP(config.n_actuators, hidden=tuple(config.hidden), use_time=config.use_time)
    return Problem(
        spde, actuation, policy, cost, horizon=config.horizon, rho=config.rho, name="heat1d"
    )


register(
    "heat1d",
    "1D stochastic heat equation: raise the temperature to 1 on two regions (paper §7)",
    Heat1DConfig,
    build,
    train_defaults={"iterations": 400, "rollouts": 200},
)
