"""heat3d — heat two boxes inside a cube under coloured noise: the 3D path of the library.

    h_t = eps Δh + sum_i m_i(x) u_i + rho^{-1/2} Q^{1/2} dW/dt,  h = 0 on the boundary,

on ``[0, a]^3`` with 16 x 16 x 16 interior nodes, semi-implicit Euler–Maruyama with
``dt = 0.02`` up to ``T = 1``. The implicit solve is the sine-transform solve of
:class:`~stso_jax.solvers.SpectralImplicitSolver` (``solver="spectral"``), so rollouts step in
its modal coordinates (one 3D transform per step), where the coloured noise is a pointwise
product. The noise is Q-Wiener with ``q_k = (1 + lambda_k / lambda_1)^(-2)``
(:mod:`stso_jax.coloured_noise`). Cost
``J = sum_n sum_j kappa (h_n(j) - h_des(j))^2 1_S(j) dV dt`` with ``h_des = 1`` on
``[0.2, 0.45]^3 a`` and ``h_des = 0.5`` on ``[0.55, 0.8]^3 a``. Eight Gaussian actuators start
uniformly in the cube; the policy is an MLP with one hidden layer of 32 ReLU units on the
4096 nodal values.

Parameter choices:

* 16^3 nodes: a box of side ``0.25 a`` holds 4^3 nodes (as on every grid from 13^3 on); the
  update stays within the zoo's budget (about 0.1 s with 32 rollouts on the 2-core CPU: 300 updates
  in 30 s).
* coloured noise, ``alpha = 2``: white noise has a pointwise variance that grows with the
  grid (``1 / dV`` per unit time) and, in 3D, is not a function in the limit; for
  ``alpha > d / 2 = 1.5`` the covariance is trace class and the noise a field with bounded
  pointwise variance. It also shows the option in a default run.
* ``eps = 0.05``: the lowest mode of a box of side 0.25 decays at ``3 eps (pi / 0.25)^2 = 24``
  per unit time, so holding the targets takes sustained forcing (trained ``|u|`` up to ~5
  with width ``0.1 a`` footprints), hence ``gain = 20``.
* ``kappa = 1e4``: the boxes hold 4^3 nodes each, 1.3 % of the volume, so the uncontrolled
  ``J`` is about ``kappa x (1 + 0.25) x 0.013 = 163``; at ``kappa = 100`` it was below the
  control energy the task needs and the policy learned to do nothing.
* eight actuators (the even placement's 2 x 2 x 2 lattice); one hidden layer of 32 units, as
  the first layer's 4096 x 32 weights already are the bulk of the policy.
* training: 300 updates of 32 rollouts, policy learning rate ``3e-3``, position learning rate
  0.05 (at most 0.85 of a cell per step; at 0.02 an actuator that starts far from a box may
  not reach it within the 300 updates, and its seed ends with a ratio several times larger).
* ``grad_clip = 3``: a few iterations of a run backpropagate a gradient 26 to 18 700 times
  the median norm, and without clipping one such iteration ended a run well above the others
  (seed 1's co-design at 0.195; the even layout of seed 0 at 0.50 against 0.28 and 0.29 on
  seeds 1 and 2). Clipped to three times the median norm of the last 16 gradients
  (:func:`~stso_jax.optim.clip_to_running_norm`), every seed ends within its target.

Target: held-out ratio ``<= 0.15`` for the default ``stso train heat3d``
(docs/results_zoo.md).
"""

from __future__ import annotations

import dataclasses
import typing

import stso_jax as stso
from stso_jax import _checks
from stso_jax.problems.common import ZooFields, check_regions
from stso_jax.problems.registry import register_problem

DEFAULT_REGIONS = ((0.2, 0.45, 0.2, 0.45, 0.2, 0.45, 1.0), (0.55, 0.8, 0.55, 0.8, 0.55, 0.8, 0.5))


@dataclasses.dataclass(frozen=True)
class Heat3DConfig(ZooFields):
    """Physical and task parameters of heat3d (lengths as fractions of the side ``a``).

    Attributes:
        n: interior nodes per axis (>= 4).
        length: side ``a`` (> 0).
        diffusivity: ``eps`` (> 0).
        regions: ``(x0, x1, y0, y1, z0, z1, target)`` boxes, fractions of ``a``.
    """

    grid_axes: typing.ClassVar[int] = 3
    n: int = 16
    length: float = 1.0
    diffusivity: float = 0.05
    regions: tuple[tuple[float, float, float, float, float, float, float], ...] = DEFAULT_REGIONS
    dt: float = 0.02
    rho: float = 100.0
    kappa: float = 1e4
    noise_alpha: float | None = 2.0
    n_actuators: int = 8
    actuator_width: float = 0.1
    actuator_gain: float = 20.0
    init_low: float = 0.0
    init_high: float = 1.0
    hidden: tuple[int, ...] = (32,)

    def __post_init__(self):
        super().__post_init__()
        _checks.positive_int("n", self.n, minimum=4)
        _checks.positive_fields(self, "length", "diffusivity")
        check_regions(self.regions, n_axes=3)


@register_problem(
    "heat3d",
    description="3D stochastic heat equation in a cube, coloured noise: heat one box to 1 and "
    "another to 0.5",
    train_defaults={
        "iterations": 300,
        "rollouts": 32,
        "policy_lr": 3e-3,
        "position_lr": 0.05,
        "grad_clip": 3.0,
    },
)
def build(config: Heat3DConfig) -> stso.Problem:
    """The heat3d :class:`~stso_jax.problem.Problem` for ``config``."""
    a = config.length
    grid = stso.Grid3D(config.n, config.n, config.n, a, a, a, "dirichlet")
    spde = stso.HeatEquation(grid, config.dt, diffusivity=config.diffusivity, solver="spectral")
    regions = [
        (((x0 * a, x1 * a), (y0 * a, y1 * a), (z0 * a, z1 * a)), target)
        for x0, x1, y0, y1, z0, z1, target in config.regions
    ]
    cost = stso.region_tracking_cost(grid, regions, kappa=config.kappa)
    return config.problem(spde, cost, length=a, name="heat3d")
