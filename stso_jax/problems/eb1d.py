"""eb1d — suppress the initial oscillation of a simply supported Euler–Bernoulli beam (paper eq.
EB_SPDE, EB_matrix_form).

    y_tt + (y_xx + C_d y_xxt)_xx + mu y_t = sum_i m_i(x) u_i + rho^{-1/2} dW/dt,
    y = y_xx = 0 at x = 0, a,   y(0, x) = A sin(k_0 pi x / a),  y_t(0, x) = 0,

as the first-order system in ``(y, v)`` with control and noise as forces on ``v``, on
``[0, a]`` with 64 interior vertices, up to ``T = 1``
(:class:`~stso_jax.spde.euler_bernoulli.EulerBernoulliBeam`, exact propagator
``X_{n+1} = e^{A dt}(X_n + G impulse_n)``). Cost
``J = sum_n sum_j kappa y_n(j)^2 1_S(j) dV dt`` on the whole beam ``S = [0, a]``. Four Gaussian
actuators start uniformly in ``[0.4a, 0.6a]``; the policy is a 64-64 ReLU MLP on the
128 values of ``(y, v)``.

Parameter choices the paper leaves open:

* Shared with heat1d: 64 nodes (the paper's), four actuators of initial width ``0.05 a`` (the
  paper gives no count or width; heat1d's choice, kept so that the problems compare), a
  64-64 ReLU MLP (the paper's two hidden layers, Xavier initialisation).
* ``a = 1``: mode ``k`` has angular frequency ``(k pi / a)^2``; ``k_0 = 3`` (88.8 rad/s, 14
  periods in ``T``) has its middle antinode inside the initial box, so the actuators can act on
  it from where they start.
* ``C_d = 1e-4``, ``mu = 0.1``: mode 3 decays at ``(C_d lam_3 + mu) / 2 = 0.44`` per unit time,
  so uncontrolled the oscillation lasts the whole horizon (amplitude 0.64 at ``T``), while the
  grid-scale modes excited by the noise are overdamped (``C_d lam_max ~ 3e4`` per unit time).
* ``scheme = "exponential"``, ``dt = 0.01``: the propagator is exact, so the uncontrolled decay
  is the physical one; backward Euler would damp mode 3 numerically at
  ``log(1 + omega^2 dt^2) / (2 dt) = 29`` per unit time and do the controller's job.
* ``A = 0.5``, ``rho = 1``: the noise-driven displacement (mostly mode 1, variance
  ``~ t / (2 omega_1^2)``) adds about 7 % to the uncontrolled cost.
* ``kappa = 1e6``: damping mode 3 within ~0.2 time units takes forces of order ``10^2 - 10^3``
  (control energy ``P / 2 ~ 5e3``), worth it only if ``kappa`` times the uncontrolled
  ``J / kappa ~ 0.04`` is much larger.
* ``gain = 10``: the policy sees velocities of order ``omega_3 A = 44``, so a fresh Xavier MLP
  already outputs ``O(10)``; a larger gain makes the initial random feedback pump energy in
  (``J`` 100 times the uncontrolled one at gain 30).
* training position learning rate 0.02 (``train_defaults``): the actuators travel ~0.3 to
  the outer antinodes of mode 3 (``a/6``, ``5a/6``), where damping is cheaper.
* 1000 training iterations (``train_defaults``): the learned feedback ends within 2 % of the
  exact LQ optimum at its own actuators (``stso eval RUN --baseline lqr``; 400 iterations
  leave it 1-3 % above, docs/baselines.md).
* 16 screened starts of 150 iterations each (``starts``, ``start_iterations`` in
  ``train_defaults``): from one start the co-design ends in the best placement's basin only
  sometimes (one training seed in three kept two actuators in the middle and none on the right
  third, 21 % above the LQ co-design optimum; on that seed 3 of 16 random starts reach the
  best basin), so the run trains from the best of 16 (docs/concepts.md §7). With them every
  seed of docs/baselines.md ends within 1 % of the LQ co-design optimum. About three minutes
  on two CPU cores, two of them the screening.
"""

from __future__ import annotations

import dataclasses

import numpy as np

import stso_jax as stso
from stso_jax import _checks
from stso_jax.problems.common import LineTask, check_interval
from stso_jax.problems.registry import register_problem

SCHEMES = ("exponential", "semi_implicit", "explicit")


@dataclasses.dataclass(frozen=True)
class EB1DConfig(LineTask):
    """Physical and task parameters of eb1d (region bounds as fractions of ``a``).

    Attributes:
        n_points: interior grid vertices (>= 4).
        length: beam length ``a`` (> 0).
        kelvin_voigt: ``C_d`` (>= 0).
        viscous_damping: ``mu`` (>= 0).
        mode: ``k_0`` of the initial shape ``A sin(k_0 pi x / a)`` (>= 1).
        amplitude: ``A`` (finite).
        scheme: ``"exponential"``, ``"semi_implicit"`` or ``"explicit"``.
        region: ``(start, end)`` of the scored region ``S``, fractions of ``a``.
    """

    kelvin_voigt: float = 1e-4
    viscous_damping: float = 0.1
    mode: int = 3
    amplitude: float = 0.5
    scheme: str = "exponential"
    region: tuple[float, float] = (0.0, 1.0)
    kappa: float = 1e6

    def __post_init__(self):
        super().__post_init__()
        _checks.non_negative_fields(self, "kelvin_voigt", "viscous_damping")
        _checks.positive_int("mode", self.mode)
        _checks.finite("amplitude", self.amplitude)
        _checks.one_of("scheme", self.scheme, SCHEMES)
        check_interval("region", self.region)


def plot(problem, evaluation, figures_dir) -> list:
    """The velocity channel's space-time contours (``stso plot`` draws the deflection's):
    with the deflection figure this is the paper's fig. EB, deflection on top, velocity below."""
    return [
        stso.plotting.space_time(
            problem, evaluation, figures_dir / "spacetime_velocity.png", channel=1
        )
    ]


@register_problem(
    "eb1d",
    description="1D stochastic Euler-Bernoulli beam, simply supported, Kelvin-Voigt and viscous "
    "damping: suppress the initial oscillation",
    train_defaults={
        "iterations": 1000,
        "rollouts": 100,
        "position_lr": 0.02,
        "starts": 16,
        "start_iterations": 150,
    },
    plot=plot,
)
def build(config: EB1DConfig) -> stso.Problem:
    """The eb1d :class:`~stso_jax.problem.Problem` for ``config``."""
    a = config.length
    grid = stso.Grid1D(config.n_points, a, "dirichlet")
    displacement = config.amplitude * np.sin(config.mode * np.pi * grid.x / a)
    spde = stso.EulerBernoulliBeam(
        grid,
        config.dt,
        kelvin_voigt=config.kelvin_voigt,
        viscous_damping=config.viscous_damping,
        initial=np.stack([displacement, np.zeros_like(displacement)]),
        scheme=config.scheme,
    )
    low, high = config.region
    cost = stso.region_tracking_cost(
        grid, [((low * a, high * a), 0.0)], kappa=config.kappa, n_channels=2, channel=0
    )
    return config.line_problem(grid, spde, cost, name="eb1d")
