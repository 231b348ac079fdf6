"""heat2d — heat a plate on four outer regions to 1 and a central one to 0.5 (paper §8.1).

    h_t = eps (h_xx + h_yy) + sum_i m_i(x, y) u_i + rho^{-1/2} dW/dt,  h = 0 on the boundary,

on ``[0, a]^2`` with 25 x 25 interior nodes, semi-implicit Euler–Maruyama with ``dt = 0.01`` up
to ``T = 1``. The implicit solve is the separable eigen-solve of
:class:`~stso_jax.solvers.SeparableImplicitSolver` (``4 n^{3/2}`` flops per step, not a dense
inverse; on grids of 512 x 512 and more the FFT sine-transform solve of
:class:`~stso_jax.solvers.SpectralImplicitSolver`, see ``solver``); rollouts step in its
orthonormal eigenbasis (the modal coordinates of :mod:`stso_jax.rollout`), one change of basis
per step. Cost
``J = sum_n sum_j kappa (h_n(j) - h_des(j))^2 1_S(j) dV dt`` with ``h_des = 1`` on the squares
``[0.15a, 0.35a] x [0.15a, 0.35a]`` and their mirror images in the four quadrants,
``h_des = 0.5`` on ``[0.4a, 0.6a]^2``. Five Gaussian actuators start uniformly over
the square (snapped to the grid); the policy is the CNN of :class:`~stso_jax.policies.CNN`
(two 3x3 convolutions, the first with stride 2, two 2x2 max-pools, a dense output; ReLU,
Xavier).

Parameter choices the paper leaves open:

* initial condition: the paper's is "spatially random"; here a smooth random field that obeys
  the boundary condition, ``h_0 = (A / K) sum_{k,l <= K} c_kl sin(k pi x / a) sin(l pi y / a)``
  with ``c_kl ~ N(0, 1)`` i.i.d. per rollout, ``K = 3``, ``A = 0.3`` (pointwise standard
  deviation about ``A / 2``). A white-noise field would be smoothed away within one step.
* ``eps = 0.1``: the random initial field decays over the horizon (its slowest mode by
  ``e^-2``) and heat spreads across a region (0.2 a) in about ``0.1``, so the transient is part
  of the task; holding the steady state takes ``|u| ~ 10`` on the outer actuators and a
  *negative* (cooling) centre actuator, since the outer sources overheat the centre.
* ``rho = 100``: the noise ``rho^{-1/2} dW`` then gives a pointwise standard deviation of
  about 0.15 at ``T`` on this grid; ``kappa = 1000`` makes the uncontrolled cost (about 230)
  dominate the control energy of the steady solution (``P ~ 10``).
* actuator width ``0.08 a``, gain 10 (CNN outputs of order 1 give the needed ``|u|``).
* CNN features ``(2, 4)`` and strides ``(2, 1)`` (the paper gives neither), evaluated as
  shifted-slice sums (``CNN(stencil=True)``, which runs rollouts-minor under ``vmap``): on
  this CPU the convolutions were most of an update's time. The first convolution samples
  the 25 x 25 field at every second node (13 x 13, pooled to 7 x 7; the second pools to
  4 x 4 x 4 features): a spacing of about the actuators' footprint width (0.08 a, 2 nodes)
  and under half a region's side (0.2 a, 5 nodes). It makes an update 1.6-2.3x faster than
  strides ``(1, 1)`` at a similar held-out cost (ratios 0.054-0.076 over three seeds, against
  0.049-0.073 for the stride-1 network trained with ``pathwise``; docs/results_2d.md). Runs
  written before the ``strides`` field existed load with ``(1, 1)``, the network they were
  trained with.
* trained with the ``direct`` estimator (the library default): with this CNN it reached the
  same held-out ratio as ``pathwise`` on seed 0 (0.076 and 0.075), and it is the update
  ``benchmarks/bench_update.py --workload heat2d`` times.
* ``policy="affine"`` swaps the CNN for ``u = K h + b`` on the whole field: the form of the
  optimal feedback of this linear-quadratic problem up to its time dependence, and an update
  about three quarters of the strided CNN's cost. Trained with ``--estimator direct`` and
  ``policy_lr=3e-3`` it reaches a held-out ratio of 0.11 in 1000 iterations
  (docs/results_2d.md).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax import _checks
from stso_jax.actuation import GaussianActuation
from stso_jax.cost import region_tracking_cost
from stso_jax.grid import Grid2D
from stso_jax.policies import CNN, MLP
from stso_jax.problem import Problem
from stso_jax.problems.registry import register
from stso_jax.spde.heat import HeatEquation

POLICIES = ("cnn", "affine")
OUTER = ((0.15, 0.35), (0.65, 0.85))
DEFAULT_REGIONS = tuple((x0, x1, y0, y1, 1.0) for x0, x1 in OUTER for y0, y1 in OUTER) + (
    (0.4, 0.6, 0.4, 0.6, 0.5),
)


@dataclasses.dataclass(frozen=True)
class Heat2DConfig:
    """Physical and task parameters of heat2d (lengths in units of the side ``a``).

    Attributes:
        n: interior nodes per axis (>= 8).
        length: side ``a`` (> 0).
        diffusivity: ``eps`` (> 0).
        horizon: ``T`` (> 0), a whole number of steps.
        dt: time step (> 0).
        rho: inverse temperature (> 0).
        kappa: state cost weight (> 0).
        regions: ``(x0, x1, y0, y1, target)`` boxes, bounds as fractions of ``a``.
        init_amplitude: ``A >= 0`` of the random initial field (0: start from zero).
        init_modes: ``K >= 1`` sine modes per axis in the initial field.
        n_actuators: N (>= 1).
        actuator_width: initial Gaussian width, fraction of ``a`` (> 0).
        actuator_gain: scale on the policy output (> 0).
        init_low, init_high: initial positions uniform in ``[init_low a, init_high a]^2``.
        policy: ``"cnn"`` (the paper's) or ``"affine"``, a feedback ``u = K h + b`` on the whole
            field (:class:`~stso_jax.policies.MLP` without hidden layers).
        features: channels of the CNN's two convolutions (each >= 1).
        strides: strides of the CNN's two convolutions (each >= 1).
        use_time: give the policy ``t / T`` as an extra input.
        solver: implicit solve, ``"auto"`` (the separable solve, and from
            ``n >=`` :data:`~stso_jax.transforms.FFT_MIN_LENGTH` the spectral one, whose
            sine transforms are FFTs there; :func:`~stso_jax.solvers.use_spectral`),
            ``"separable"`` (eigen-solve per axis), ``"spectral"`` (sine transforms; below
            that size the same GEMMs as ``"separable"``) or ``"dense"`` (the
            ``(n^2, n^2)`` inverse; for benchmarks). Separable and spectral rollouts step in
            modal coordinates.
        cnn_stencil: evaluate the CNN's convolutions as shifted-slice sums (``CNN(stencil=
            True)``); False uses ``flax.linen.Conv`` (same network, for benchmarks).
    """

    # runs written before a field existed were made with these values (RunConfig.from_dict)
    LEGACY_VALUES: ClassVar[dict] = {"strides": (1, 1)}

    n: int = 25
    length: float = 1.0
    diffusivity: float = 0.1
    horizon: float = 1.0
    dt: float = 0.01
    rho: float = 100.0
    kappa: float = 1000.0
    regions: tuple[tuple[float, float, float, float, float], ...] = DEFAULT_REGIONS
    init_amplitude: float = 0.3
    init_modes: int = 3
    n_actuators: int = 5
    actuator_width: float = 0.08
    actuator_gain: float = 10.0
    init_low: float = 0.0
    init_high: float = 1.0
    policy: str = "cnn"
    features: tuple[int, int] = (2, 4)
    strides: tuple[int, int] = (2, 1)
    use_time: bool = False
    solver: str = "auto"
    cnn_stencil: bool = True

    def __post_init__(self):
        _checks.positive_int("n", self.n, minimum=8)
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
        _checks.non_negative("init_amplitude", self.init_amplitude)
        _checks.positive_int("init_modes", self.init_modes)
        _checks.positive_int("n_actuators", self.n_actuators)
        _checks.init_box(self.init_low, self.init_high)
        if not self.regions:
            raise ValueError("regions must hold at least one (x0, x1, y0, y1, target) box")
        for region in self.regions:
            if (
                len(region) != 5
                or not 0.0 <= region[0] <= region[1] <= 1.0
                or not 0.0 <= region[2] <= region[3] <= 1.0
            ):
                raise ValueError(
                    "regions must be (x0, x1, y0, y1, target) with 0 <= x0 <= x1 <= 1 and "
                    f"0 <= y0 <= y1 <= 1, got {region!r}"
                )
        if not isinstance(self.features, (tuple, list)) or len(self.features) != 2:
            raise ValueError(f"features must be two channel counts, got {self.features!r}")
        for width in self.features:
            _checks.positive_int("features", width)
        if not isinstance(self.strides, (tuple, list)) or len(self.strides) != 2:
            raise ValueError(f"strides must be two ints >= 1, got {self.strides!r}")
        for stride in self.strides:
            _checks.positive_int("strides", stride)
        _checks.one_of("policy", self.policy, POLICIES)
        _checks.one_of("solver", self.solver, ("auto", "separable", "spectral", "dense"))
        if not isinstance(self.cnn_stencil, bool):
            raise ValueError(f"cnn_stencil must be true or false, got {self.cnn_stencil!r}")


def random_sine_field(grid, amplitude: float, modes: int):
    """``key -> h_0``: ``(A / K) sum_{k,l <= K} c_kl sin(k pi x / a) sin(l pi y / a)``,
    ``c_kl ~ N(0, 1)``; a field of shape ``grid.shape`` that vanishes on the boundary."""
    k = np.arange(1, modes + 1)
    basis = [
        np.sin(np.pi * np.outer(axis, k) / length) for axis, length in zip(grid.axes, grid.lengths)
    ]  # (n_axis, K) per axis

    def initial(key):
        c = jax.random.normal(key, (modes, modes))
        bx, by = (jnp.asarray(b, c.dtype) for b in basis)
        return (amplitude / modes) * bx @ c @ by.T

    return initial


def build(config: Heat2DConfig) -> Problem:
    """The heat2d :class:`~stso_jax.problem.Problem` for ``config``."""
    a = config.length
    grid = Grid2D(config.n, config.n, a, a, "dirichlet")
    initial = (
        random_sine_field(grid, config.init_amplitude, config.init_modes)
        if config.init_amplitude > 0
        else None
    )
    spde = HeatEquation(
        grid, config.dt, diffusivity=config.diffusivity, initial=initial, solver=config.solver
    )
    regions = [
        (((x0 * a, x1 * a), (y0 * a, y1 * a)), target) for x0, x1, y0, y1, target in config.regions
    ]
    cost = region_tracking_cost(grid, regions, kappa=config.kappa)
    actuation = GaussianActuation(
        grid,
        config.n_actuators,
        gain=config.actuator_gain,
        width=config.actuator_width * a,
        init_low=config.init_low,
        init_high=config.init_high,
    )
    if config.policy == "affine":
        policy = MLP(config.n_actuators, hidden=(), use_time=config.use_time)
    else:
        policy = CNN(
            config.n_actuators,
            features=tuple(config.features),
            strides=tuple(config.strides),
            use_time=config.use_time,
            stencil=config.cnn_stencil,
        )
    return Problem(
        spde, actuation, policy, cost, horizon=config.horizon, rho=config.rho, name="heat2d"
    )


def plot(problem, evaluation, figures_dir):
    """``stso plot`` hook: contours at t = 0, T/2, T (:mod:`stso_jax.plotting.fields_2d`)."""
    from stso_jax.plotting.fields_2d import heat2d_figures

    return heat2d_figures(problem, evaluation, figures_dir)


def region_metrics(problem, evaluation) -> dict:
    """Mean final temperature (over the held-out rollouts and the nodes of the target regions
    that share a target value), controlled and uncontrolled, keyed by the target value."""
    inside = problem.cost.weight[0] > 0
    target = problem.cost.target[0]
    out = {}
    for value in np.unique(target[inside]):
        nodes = inside & (target == value)
        for name, stats in (
            ("controlled", evaluation.controlled),
            ("uncontrolled", evaluation.uncontrolled),
        ):
            out[f"final_mean_{name}_target_{value:g}"] = float(
                stats.state_mean[-1, 0][nodes].mean()
            )
    return out


register(
    "heat2d",
    "2D stochastic heat equation: four outer regions to 1, the centre to 0.5 (paper §8.1)",
    Heat2DConfig,
    build,
    train_defaults={
        "iterations": 1000,
        "rollouts": 100,
        "estimator": "direct",
    },
    plot=plot,
    metrics=region_metrics,
)
