"""softlimb2d — lift the tip of a soft limb by one unit against 100x gravity (paper §8.2).

The continuum-elastic SPDE of :mod:`stso_jax.spde.soft_limb` on a 9 x 3 lattice of free
particles (spacing ``l = 1``, the root column clamped; 108 states), stepped by explicit
symplectic Euler, driven by ten muscular-hydrostat actuators
(:class:`~stso_jax.actuation.HydrostatActuation`) snapped to particles and initialised uniformly
over the body, with the paper's CNN policy (dense output layer zero-initialised, so training
starts from the uncontrolled limb). The limb starts straight, level and at rest. Cost, on the
tip column's displacement ``d``:

    J = sum_n sum_tip kappa ((d_x)^2 + (d_y - lift)^2) dV dt
        + sum_tip kappa_T ((d_x)^2 + (d_y - lift)^2) dV     (at T),

i.e. the tip up by ``lift = 1`` with its ``x`` held.

Parameter choices the paper leaves open, in SI-like units (length ``l``, time s):

* ``k = 3e6``, ``mu = 1.5e6``, ``rho_m = 1``, ``g = 981``: the uncontrolled limb sags 0.59 at
  its tip (static), its first bending mode has ``omega_1 = 49.6`` (period 0.127 s) and the
  lattice's highest mode ``omega_max = 2 sqrt(k / (rho_m l^2)) = 3464``.
* ``tau = 4e-4``: ``tau omega_max = 1.39`` makes the explicit step's limit
  ``2 tau / (1 + tau^2 omega_max^2) = 2.74e-4`` near its largest possible value
  ``1 / omega_max``; the bending mode is then lightly damped (``zeta_1 = 0.01``), so the
  uncontrolled limb swings between level and twice its static sag.
* substep ``h = 7.5e-5`` (0.27 of the limit, a margin for members stiffening under stretch),
  twenty substeps per control step ``dt = 1.5e-3``, horizon ``T = 0.3`` (2.4 bending periods,
  200 control steps). Measured, not derived: with the scaled velocities below, ten substeps
  let training seed 1 diverge (NaN at iteration 130), twenty none of three seeds
  (docs/results_2d.md). The actuation's force is held over a control step (as the noise
  increment is), so the substeps integrate the passive lattice.
* ``rho = 0.01``: the noise moves the uncontrolled tip by about 0.025 (standard deviation).
* ``kappa = 1e12``, ``kappa_T = 1e11``: muscle forces are of order ``1e5`` (force density)
  against a noise scale ``rho^{-1/2} (dt dV)^{-1/2} ~ 260``, so the control energy of a lift
  is ``P ~ 1e11``; the state cost (``~2.6 kappa`` uncontrolled) must dominate it.
* actuator gain 0.05 (strain per unit policy output), saturation ``a_max = 0.1``, footprint
  width ``l / 2``; CNN features ``(8, 8)`` (``(4, 4)`` plateaued with the tip at 0.87, with
  the raw state).
* the policy sees the velocities divided by ``velocity_scale = 50`` (about ``omega_1 l``), so
  that they are of the order of the displacements: velocities of a few hundred ``l / s`` occur
  under control, and with the raw state a single policy update could turn a working feedback
  into one that shook the lattice until members were compressed to a tenth of their rest
  length and the rollout went to NaN (training seeds 1 and 2 at iterations 51 and 177).

Training defaults (docs/results_2d.md): the ``direct`` estimator (backpropagation of
``mean(J + P / 2)``), policy learning rate ``5e-4``, 400 iterations after
screening 6 starts of 100 iterations (``starts``, docs/concepts.md §7). The learned feedback
sits near a stability boundary of the lattice's fast modes: one update can turn a working
feedback into one that shakes the limb until its rollouts go to NaN, and near that boundary
single gradients reach 1e5 times their usual norm. The training guard
(:mod:`stso_jax.training.core`) undoes the first kind of update and skips the second. Which
training seeds fall off that edge or stall depends on the initial design: from one start,
seed 4's gradients overflow until the guard stops the run, and seed 3 ends 22 % short; from the
best of 6 screened starts every one of seeds 0-4 ends with the tip within 15 % (4 starts
left seed 3 on its own). The ``pathwise`` estimator does not work here: with
``rho Jt ~ 1e10`` all the Gibbs weight sits on one rollout and its gradient scales like
``(rho Jt)^2``, beyond float32's range within a few iterations.
"""

from __future__ import annotations

import dataclasses

import numpy as np

import stso_jax as stso
from stso_jax import _checks
from stso_jax.problems.registry import register_problem


@dataclasses.dataclass(frozen=True)
class SoftLimb2DConfig:
    """Physical and task parameters of softlimb2d (lengths in units of the spacing ``l``).

    Attributes:
        n_columns: free particle columns (>= 2); the root column is extra and clamped.
        n_rows: particle rows (>= 2).
        spacing: rest spacing ``l`` (> 0).
        density: ``rho_m`` (> 0), mass per area.
        tensile: ``k`` (> 0).
        shear: ``mu`` (> 0).
        retardation: Kelvin–Voigt ``tau`` (> 0).
        gravity: ``g >= 0``, acceleration in ``-y``.
        dt: control step (> 0); ``dt / substeps`` must be within the stability limit.
        substeps: explicit substeps per control step (>= 1).
        horizon: ``T`` (> 0), a whole number of control steps.
        rho: inverse temperature (> 0).
        kappa: running cost weight (> 0).
        terminal_kappa: terminal cost weight (>= 0).
        lift: target tip displacement in ``y`` (length units).
        n_actuators: N (>= 1).
        actuator_width: footprint width, fraction of ``l`` (> 0).
        actuator_gain: strain command per unit policy output (> 0).
        max_activation: saturation of a particle's activation, in (0, 0.25).
        features: channels of the CNN's two convolutions (each >= 1).
        velocity_scale: the policy sees the velocities divided by this (> 0, length per
            time), the displacements as they are (null: the raw state).
        use_time: give the policy ``t / T`` as an extra input.
    """

    n_columns: int = 9
    n_rows: int = 3
    spacing: float = 1.0
    density: float = 1.0
    tensile: float = 3e6
    shear: float = 1.5e6
    retardation: float = 4e-4
    gravity: float = 9.81 * 100.0  # the paper's gravity, 100x normal
    dt: float = 1.5e-3
    substeps: int = 20
    horizon: float = 0.3
    rho: float = 0.01
    kappa: float = 1e12
    terminal_kappa: float = 1e11
    lift: float = 1.0
    n_actuators: int = 10
    actuator_width: float = 0.5
    actuator_gain: float = 0.05
    max_activation: float = 0.1
    features: tuple[int, int] = (8, 8)
    velocity_scale: float | None = 50.0
    use_time: bool = False

    def __post_init__(self):
        _checks.positive_int("n_columns", self.n_columns, minimum=2)
        _checks.positive_int("n_rows", self.n_rows, minimum=2)
        _checks.positive_fields(
            self, "spacing", "density", "tensile", "shear", "retardation", "dt", "horizon"
        )
        _checks.positive_fields(self, "rho", "kappa", "actuator_width", "actuator_gain")
        _checks.non_negative("gravity", self.gravity)
        _checks.non_negative("terminal_kappa", self.terminal_kappa)
        _checks.positive_int("substeps", self.substeps)
        _checks.positive_int("n_actuators", self.n_actuators)
        _checks.finite("lift", self.lift)
        if not 0.0 < self.max_activation < 0.25:
            raise ValueError(f"max_activation must be in (0, 0.25), got {self.max_activation!r}")
        if self.velocity_scale is not None:
            _checks.positive("velocity_scale", self.velocity_scale)
        if not isinstance(self.features, tuple) or len(self.features) != 2:
            raise ValueError(f"features must be two channel counts, got {self.features!r}")
        for width in self.features:
            _checks.positive_int("features", width)


def tip_cost(grid, lift: float, kappa: float, terminal_kappa: float):
    """Tracking of the tip column: ``d_x -> 0``, ``d_y -> lift`` on every tip particle."""
    weight = np.zeros((4, *grid.shape))
    weight[0:2, -1, :] = 1.0
    target = np.zeros((4, *grid.shape))
    target[1, -1, :] = lift
    terminal = terminal_kappa * weight if terminal_kappa > 0 else None
    return stso.TrackingCost(grid, target, kappa * weight, terminal_weight=terminal)


def plot(problem, evaluation, figures_dir):
    """``stso plot`` hook: final shapes and a rollout GIF (:mod:`stso_jax.plotting.fields_2d`)."""
    return stso.plotting.softlimb_figures(problem, evaluation, figures_dir)


def tip_metrics(problem, evaluation) -> dict:
    """Final tip displacement (mean over the tip column and the held-out rollouts), controlled
    and uncontrolled, and the controlled tip's distance from the target as a fraction of it.

    ``tip_*_std`` is the rollout standard deviation of a tip particle's displacement, averaged
    over the tip column (length units, as the state).
    """
    lift = float(problem.cost.target[1, -1, 0])
    out = {"tip_target_y": lift}
    for name, stats in (
        ("controlled", evaluation.controlled),
        ("uncontrolled", evaluation.uncontrolled),
    ):
        mean = stats.state_mean[-1, 0:2, -1, :].mean(axis=-1)
        std = stats.state_std[-1, 0:2, -1, :].mean(axis=-1)
        out[f"tip_{name}_x"], out[f"tip_{name}_y"] = float(mean[0]), float(mean[1])
        out[f"tip_{name}_x_std"], out[f"tip_{name}_y_std"] = float(std[0]), float(std[1])
    if lift:
        error = np.hypot(out["tip_controlled_x"], out["tip_controlled_y"] - lift)
        out["tip_relative_error"] = float(error / abs(lift))
    return out


@register_problem(
    "softlimb2d",
    description="2D soft robotic limb (particle lattice, muscular hydrostat): tip up one unit "
    "(paper §8.2)",
    train_defaults={
        "iterations": 400,
        "rollouts": 50,
        "estimator": "direct",
        "policy_lr": 5e-4,
        "position_lr": 0.05,
        "starts": 6,
        "start_iterations": 100,
    },
    plot=plot,
    metrics=tip_metrics,
)
def build(config: SoftLimb2DConfig) -> stso.Problem:
    """The softlimb2d :class:`~stso_jax.problem.Problem` for ``config``."""
    grid = stso.limb_grid(config.n_columns, config.n_rows, config.spacing)
    limb = stso.SoftLimb(
        grid,
        config.dt,
        tensile=config.tensile,
        shear=config.shear,
        retardation=config.retardation,
        density=config.density,
        gravity=config.gravity,
        substeps=config.substeps,
    )
    actuation = stso.HydrostatActuation(
        limb,
        config.n_actuators,
        gain=config.actuator_gain,
        width=config.actuator_width * config.spacing,
        max_activation=config.max_activation,
    )
    policy = stso.CNN(
        config.n_actuators,
        features=tuple(config.features),
        zero_init_output=True,
        use_time=config.use_time,
        input_scale=None
        if config.velocity_scale is None
        else (1.0, 1.0, 1.0 / config.velocity_scale, 1.0 / config.velocity_scale),
    )
    cost = tip_cost(grid, config.lift, config.kappa, config.terminal_kappa)
    return stso.Problem(
        limb, actuation, policy, cost, horizon=config.horizon, rho=config.rho, name="softlimb2d"
    )
