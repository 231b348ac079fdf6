"""cahn_hilliard1d — steer spinodal decomposition into a prescribed phase pattern.

    u_t = (u^3 - u - gamma u_xx)_xx + sum_i m_i(x) u_i + rho^{-1/2} dW/dt,  periodic on [0, L),
    u(0, x) = 0.1 z(x),  z ~ N(0, I) per node,

on ``L = 1`` with 64 nodes, ETDRK2 (the stabilised split, ``s = 2``) with ``dt = 0.01`` up to
``T = 1`` (:class:`~stso_jax.spde.cahn_hilliard.CahnHilliardEquation`). Uncontrolled, the
quenched mixture separates within ``~0.1`` into a random pattern of two to three domain pairs
that then coarsens very slowly. Cost ``J = kappa sum_n sum_j (u_n(j) - u*(j))^2 dV dt`` on the
whole ring with ``u* = +1`` on ``[0.1, 0.35] L`` and ``[0.55, 0.8] L``, ``-1`` elsewhere: the
separation must produce this pattern (the mean of ``u*`` is the mixture's, 0). Four Gaussian
actuators start uniformly over the ring; the policy is a 64-64 ReLU MLP.

Parameter choices:

* ``gamma = 1e-3``: walls of width ``sqrt(2 gamma) = 0.045`` (three nodes); the fastest
  spinodal wavelength ``2 pi sqrt(2 gamma) = 0.28``, so the free pattern has about as many
  domains as the target and differs from it in where they are.
* ETDRK2, ``dt = 0.01``: stable with the split (phases within ``+-1`` to 3 %, measured up to
  ``T = 1``; the explicit limit of ``gamma u_xxxx`` is ``dx^4 / (8 gamma) = 7e-6``). The
  fastest spinodal mode grows at ``1 / (4 gamma) = 250`` per unit time, so the first few steps
  decide the pattern, and the policy has to act in them.
* ``rho = 100``, ``kappa = 10``, ``gain = 5``: the uncontrolled ``J`` is about 16; the noise
  seeds the separation as much as the initial mixture does. The policy starts from a zero
  output layer (``zero_init_output``): from a random feedback at this gain the explicit
  ``Δ(u^3)`` of some seeds' first rollouts is not finite, and nothing can be learned.
* control and noise are not conservative: they move the mean (the equation's mass), which
  a forcing that writes a pattern needs.
* training: 300 updates of 64 rollouts, the library's learning rates.

Target: held-out ratio ``<= 0.25`` for the default ``stso train cahn_hilliard1d``
(docs/results_zoo.md).
"""

from __future__ import annotations

import dataclasses

import stso_jax as stso
from stso_jax import _checks
from stso_jax.problems.common import ZooFields, check_regions, interval_regions
from stso_jax.problems.registry import register_problem


@dataclasses.dataclass(frozen=True)
class CahnHilliard1DConfig(ZooFields):
    """Physical and task parameters of cahn_hilliard1d (lengths as fractions of ``L``).

    Attributes:
        n_points: grid nodes (>= 8).
        length: ring length ``L`` (> 0).
        gamma: ``gamma`` of ``-gamma Δ²u`` (> 0), length^2.
        stabilisation: ``s >= 0`` of the stabilised split.
        mixture_std: standard deviation of the initial mixture per node (>= 0).
        regions: ``(start, end, target)`` of the ``+1`` domains, fractions of ``L``; the rest
            of the ring is to be ``-1``.
    """

    n_points: int = 64
    length: float = 1.0
    gamma: float = 1e-3
    stabilisation: float = 2.0
    mixture_std: float = 0.1
    regions: tuple[tuple[float, float, float], ...] = ((0.1, 0.35, 1.0), (0.55, 0.8, 1.0))
    horizon: float = 1.0
    dt: float = 0.01
    rho: float = 100.0
    kappa: float = 10.0
    actuator_gain: float = 5.0
    init_low: float = 0.0
    init_high: float = 1.0
    zero_init_output: bool = True

    def __post_init__(self):
        super().__post_init__()
        _checks.positive_int("n_points", self.n_points, minimum=8)
        _checks.positive_fields(self, "length", "gamma")
        _checks.non_negative_fields(self, "stabilisation", "mixture_std")
        check_regions(self.regions)


@register_problem(
    "cahn_hilliard1d",
    description="1D stochastic Cahn–Hilliard equation on a ring: steer a quenched mixture into "
    "a prescribed two-domain pattern",
    train_defaults={"iterations": 300, "rollouts": 64},
)
def build(config: CahnHilliard1DConfig) -> stso.Problem:
    """The cahn_hilliard1d :class:`~stso_jax.problem.Problem` for ``config``."""
    L = config.length
    grid = stso.Grid1D(config.n_points, L, "periodic")
    spde = stso.spde.CahnHilliardEquation(
        grid,
        config.dt,
        gamma=config.gamma,
        stabilisation=config.stabilisation,
        initial=stso.spde.UniformMixture(grid, 0.0, config.mixture_std),
    )
    regions = [((0.0, L), -1.0)] + interval_regions(config.regions, L)
    cost = stso.region_tracking_cost(grid, regions, kappa=config.kappa)
    return config.problem(spde, cost, length=L, name="cahn_hilliard1d")
