"""cdr1d — regulate an unstable convection–diffusion–reaction flow to zero (the equation of
controlgym's convection_diffusion_reaction, with parameters of its own, noise and learned
actuator positions).

    u_t = D u_xx - c u_x + r u + sum_i m_i(x) u_i + rho^{-1/2} dW/dt,  periodic on [0, L),
    u(0, x) = 0.5 + cos(2 pi x / L),

on ``L = 1`` with 64 nodes up to ``T = 1``, ``dt = 0.01``, with the exact exponential step of
the linear operator (:class:`~stso_jax.spde.convection_diffusion_reaction.
ConvectionDiffusionReaction`, ``scheme="etd1"``). Cost
``J = kappa sum_n sum_j u_n(j)^2 dV dt`` on the whole ring. Four Gaussian actuators start
uniformly over the ring; the policy is a 64-64 ReLU MLP.

Parameter choices:

* only the equation, its signs and the ring are controlgym's: its defaults (a smaller
  diffusivity, speed and reaction rate, a pulse as initial state, 200 nodes, a horizon of 10,
  eight top-hat actuators) grow slowly; the values below make the instability the task
  within a short horizon.
* ``D = 0.01``, ``r = 1``: the mean grows at rate 1 and the first Fourier pair at 0.61, the
  others decay; ``c = 0.5`` carries a disturbance half-way round the ring in ``T`` and turns
  the unstable pair into a travelling wave (cell Péclet number ``c dx / 2D = 0.39``).
* ``T = 1``: uncontrolled, the unstable modes grow by ``e`` and ``e^0.6``; over longer
  horizons the uncontrolled cost grows exponentially and any stabilising controller has a
  ratio near 0 (0.002 at ``T = 2`` with ``r = 1.5``), which says little.
* exact step: backward Euler would damp the advected modes numerically and do part of the
  controller's work.
* ``rho = 100``, ``kappa = 10``, ``gain = 2``: the uncontrolled ``J`` is about 18 (7.5 per
  unit time at the start); the trained controls are ``|u| ~ 2``.
* training: 300 updates of 64 rollouts, the library's learning rates.

Target: held-out ratio ``<= 0.08`` for the default ``stso train cdr1d``
(docs/results_zoo.md).
"""

from __future__ import annotations

import dataclasses

import numpy as np

import stso_jax as stso
from stso_jax import _checks
from stso_jax.problems.common import ZooFields
from stso_jax.problems.registry import register_problem


@dataclasses.dataclass(frozen=True)
class CDR1DConfig(ZooFields):
    """Physical and task parameters of cdr1d (lengths as fractions of ``L``).

    Attributes:
        n_points: grid nodes (>= 8).
        length: ring length ``L`` (> 0).
        diffusivity: ``D`` (> 0).
        velocity: ``c`` (finite).
        reaction: ``r`` (finite).
        initial_mean: mean of ``u_0`` (finite).
        initial_amplitude: amplitude of the first Fourier mode of ``u_0`` (finite).
    """

    n_points: int = 64
    length: float = 1.0
    diffusivity: float = 0.01
    velocity: float = 0.5
    reaction: float = 1.0
    initial_mean: float = 0.5
    initial_amplitude: float = 1.0
    horizon: float = 1.0
    dt: float = 0.01
    rho: float = 100.0
    kappa: float = 10.0
    actuator_gain: float = 2.0
    init_low: float = 0.0
    init_high: float = 1.0

    def __post_init__(self):
        super().__post_init__()
        _checks.positive_int("n_points", self.n_points, minimum=8)
        _checks.positive_fields(self, "length", "diffusivity")
        for name in ("velocity", "reaction", "initial_mean", "initial_amplitude"):
            _checks.finite(name, getattr(self, name))


@register_problem(
    "cdr1d",
    description="1D stochastic convection–diffusion–reaction equation on a ring, unstable: "
    "regulate to u = 0",
    train_defaults={"iterations": 300, "rollouts": 64},
)
def build(config: CDR1DConfig) -> stso.Problem:
    """The cdr1d :class:`~stso_jax.problem.Problem` for ``config``."""
    L = config.length
    grid = stso.Grid1D(config.n_points, L, "periodic")
    u0 = config.initial_mean + config.initial_amplitude * np.cos(2 * np.pi * grid.x / L)
    spde = stso.spde.ConvectionDiffusionReaction(
        grid,
        config.dt,
        diffusivity=config.diffusivity,
        velocity=config.velocity,
        reaction=config.reaction,
        initial=u0,
    )
    cost = stso.region_tracking_cost(grid, [((0.0, L), 0.0)], kappa=config.kappa)
    return config.problem(spde, cost, length=L, name="cdr1d")
