"""ks1d — stabilise the chaotic Kuramoto–Sivashinsky equation to zero.

    u_t = -u_xx - u_xxxx - u u_x + sum_i m_i(x) u_i + rho^{-1/2} dW/dt,  periodic on [0, L),

with ``L = 22`` on 64 nodes, ETDRK2 with ``dt = 0.1`` up to ``T = 20``
(:class:`~stso_jax.spde.kuramoto_sivashinsky.KuramotoSivashinsky`). Each rollout starts from
one of 32 states on the chaotic attractor (the ends of 32 noise-free trajectories of 100 time
units from random smooth starts; :func:`~stso_jax.spde.kuramoto_sivashinsky.attractor_states`).
Cost
``J = kappa sum_n sum_j u_n(j)^2 dV dt`` on the whole ring: drive the chaos to the unstable
state ``u = 0`` and hold it there. Four Gaussian actuators start uniformly over the ring; the
policy is a 64-64 ReLU MLP.

Parameter choices:

* ``L = 22``, the domain of the deep-RL control studies of KS (Bucci et al. 2019): three
  unstable wavenumber pairs (growth rates 0.075, 0.22, 0.19 at ``k = 1, 2, 3``) and a
  low-dimensional chaotic attractor. 64 nodes (``dx = 0.34``) resolve its dissipation range:
  the grid's shortest wave decays at ``16 / dx^4 - 4 / dx^2 ~ 1100`` per unit time (the
  symbol of the finite differences at the Nyquist wavenumber).
* ETDRK2 at ``dt = 0.1`` takes the stiff ``u_xxxx`` exactly (the explicit limit is
  ``1.7e-3``); it is stable on the attractor to ``dt = 0.25`` (tests/test_schemes.py), and 0.1
  leaves a margin for controlled and noisy states.
* ``T = 20``: about four e-foldings of the fastest unstable mode, so a controller must both
  bring the chaos down and hold it there.
* ``rho = 100``: the mean of ``u`` is neutral (every term but the impulse is a derivative) and
  random-walks with variance ``t / (rho L)``; at ``rho = 10`` the held state's cost was three
  times larger and the task mostly noise rejection.
* ``kappa = 1``: the uncontrolled ``J`` is about 630 (``int u^2 dx`` about 32 on the
  attractor under the noise), the trained controls spend ``P / 2 ~ 16``.
* ``gain = 0.5``, width ``0.05 L``, and a policy that starts from a zero output layer
  (``zero_init_output``, the uncontrolled system at iteration 0): a fresh Xavier MLP's random
  feedback can drive the explicit advection unstable within the horizon (non-finite costs
  from the first iterations on, at gain 1 on most seeds, at 0.5 on some placements).
* training (``train_defaults``): 300 updates of 64 rollouts, policy learning rate ``3e-3``,
  position learning rate 0.05 (length units per step: a seventh of a cell).

Target: held-out ratio (controlled / uncontrolled state cost) ``<= 0.25`` for the default
``stso train ks1d`` (docs/results_zoo.md).
"""

from __future__ import annotations

import dataclasses

import stso_jax as stso
from stso_jax import _checks
from stso_jax.problems.common import ZooFields
from stso_jax.problems.registry import register_problem

SCHEMES = ("etdrk2", "etd1")


@dataclasses.dataclass(frozen=True)
class KS1DConfig(ZooFields):
    """Physical and task parameters of ks1d (actuator sizes as fractions of ``L``).

    Attributes:
        n_points: grid nodes (>= 16).
        length: domain length ``L`` (> 0).
        hyperviscosity: ``nu`` of ``nu u_xxxx`` (> 0).
        scheme: ``"etdrk2"`` or ``"etd1"`` (:mod:`stso_jax.spde.base`).
        n_initial: attractor states the initial condition is drawn from (>= 1).
        burn_in: time each of their trajectories runs from its random start (> 0).
    """

    n_points: int = 64
    length: float = 22.0
    hyperviscosity: float = 1.0
    scheme: str = "etdrk2"
    n_initial: int = 32
    burn_in: float = 100.0
    horizon: float = 20.0
    dt: float = 0.1
    rho: float = 100.0
    kappa: float = 1.0
    n_actuators: int = 4
    actuator_width: float = 0.05
    actuator_gain: float = 0.5
    init_low: float = 0.0
    init_high: float = 1.0
    zero_init_output: bool = True

    def __post_init__(self):
        super().__post_init__()
        _checks.positive_int("n_points", self.n_points, minimum=16)
        _checks.positive_int("n_initial", self.n_initial)
        _checks.positive_fields(self, "length", "hyperviscosity", "burn_in")
        _checks.one_of("scheme", self.scheme, SCHEMES)


@register_problem(
    "ks1d",
    description="1D stochastic Kuramoto–Sivashinsky equation, periodic, L = 22: stabilise the "
    "chaos to u = 0",
    train_defaults={"iterations": 300, "rollouts": 64, "policy_lr": 3e-3, "position_lr": 0.05},
)
def build(config: KS1DConfig) -> stso.Problem:
    """The ks1d :class:`~stso_jax.problem.Problem` for ``config``."""
    L = config.length
    grid = stso.Grid1D(config.n_points, L, "periodic")
    snapshots = stso.spde.attractor_states(
        grid,
        config.dt,
        count=config.n_initial,
        burn_in=config.burn_in,
        hyperviscosity=config.hyperviscosity,
    )
    spde = stso.spde.KuramotoSivashinsky(
        grid,
        config.dt,
        hyperviscosity=config.hyperviscosity,
        initial=stso.spde.StateBank(snapshots),
        scheme=config.scheme,
    )
    cost = stso.region_tracking_cost(grid, [((0.0, L), 0.0)], kappa=config.kappa)
    return config.problem(spde, cost, length=L, name="ks1d")
