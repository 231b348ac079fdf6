"""heat2d — heat a plate on four outer regions to 1 and a central one to 0.5 (paper §8.1).

    h_t = eps (h_xx + h_yy) + sum_i m_i(x, y) u_i + rho^{-1/2} dW/dt,  h = 0 on the boundary,

on ``[0, a]^2`` with 25 x 25 interior nodes, semi-implicit Euler–Maruyama with ``dt = 0.01`` up
to ``T = 1``. The implicit solve is the separable eigen-solve of
:class:`~stso_jax.solvers.SeparableImplicitSolver` (``4 n^3`` multiply-adds per step on ``n x n``
nodes, not a dense inverse; on grids of 512 x 512 and more the FFT sine-transform solve of
:class:`~stso_jax.solvers.SpectralImplicitSolver`, see ``solver``); rollouts step in its
orthonormal eigenbasis (the modal coordinates of :mod:`stso_jax.rollouts`), one change of basis
per step. Cost
``J = sum_n sum_j kappa (h_n(j) - h_des(j))^2 1_S(j) dV dt`` with ``h_des = 1`` on the squares
``[0.15a, 0.35a] x [0.15a, 0.35a]`` and their mirror images in the four quadrants,
``h_des = 0.5`` on ``[0.4a, 0.6a]^2``. Five Gaussian actuators start uniformly over
the square (snapped to the grid); the policy is a 64-64 ReLU MLP on the field's 8 x 8 lowest
sine modes and ``t / T`` (:class:`~stso_jax.policies.ModalMLP`); ``policy="cnn"`` is the
paper's CNN (:class:`~stso_jax.policies.CNN`: two 3x3 convolutions, the first with stride 2,
two 2x2 max-pools, a dense output; ReLU, Xavier).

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
* the modal policy and the training schedule (docs/baselines.md): the problem is
  linear-quadratic, its optimal feedback a time-varying affine map of a smooth field, and the
  paper's CNN stays 8-9 % above that optimum at its own actuators on every training seed (its
  max-pools and ReLUs fit an affine feedback poorly), the modal MLP with ``t / T`` 1.6-1.8 %.
  ``lr_schedule="cosine_actuators"`` (``train_defaults``) lets the positions settle: each
  outer region's centre lies between two nodes, and at a constant rate one of the eight outer
  coordinates ended a node inward on every seed, 2.3 % above the LQ-optimal placement.
* ``policy="cnn"``: features ``(2, 4)`` and strides ``(2, 1)`` (the paper gives neither),
  evaluated as shifted-slice sums (``CNN(stencil=True)``, which runs rollouts-minor under
  ``vmap``, faster here than XLA:CPU's convolutions). The first convolution samples the
  25 x 25 field at every second node (13 x 13, pooled to 7 x 7; the second pools to
  4 x 4 x 4 features): a spacing of about the actuators' footprint width
  (0.08 a, 2 nodes) and under half a region's side (0.2 a, 5 nodes). It makes an update
  1.6x faster than strides ``(1, 1)`` at a similar held-out cost (docs/results_2d.md).
* trained with the ``direct`` estimator (the library default), the update
  ``benchmarks/bench_update.py --workload heat2d`` times: with the CNN it reached about the
  held-out ratio of ``pathwise`` on seed 0 (0.079 against 0.075).
* ``policy="affine"`` is ``u = K h + b`` on the whole field: the form of the
  optimal feedback of this linear-quadratic problem up to its time dependence, and an update
  about two thirds of the strided CNN's cost. Trained with ``--estimator direct`` and
  ``policy_lr=3e-3`` it reaches a held-out ratio of 0.11 in 1000 iterations
  (docs/results_2d.md).
"""

from __future__ import annotations

import dataclasses
import typing

import numpy as np

import stso_jax as stso
from stso_jax import _checks
from stso_jax.problems.common import ActuatorFields, TaskFields, check_regions, check_widths
from stso_jax.problems.registry import register_problem

POLICIES = ("cnn", "affine", "modal")
SOLVERS = ("auto", "separable", "spectral", "dense")
OUTER = ((0.15, 0.35), (0.65, 0.85))
DEFAULT_REGIONS = tuple((x0, x1, y0, y1, 1.0) for x0, x1 in OUTER for y0, y1 in OUTER) + (
    (0.4, 0.6, 0.4, 0.6, 0.5),
)


@dataclasses.dataclass(frozen=True)
class Heat2DConfig(ActuatorFields, TaskFields):
    """Physical and task parameters of heat2d (lengths in units of the side ``a``).

    Attributes:
        n: interior nodes per axis (>= 8).
        length: side ``a`` (> 0).
        diffusivity: ``eps`` (> 0).
        regions: ``(x0, x1, y0, y1, target)`` boxes, bounds as fractions of ``a``.
        init_amplitude: ``A >= 0`` of the random initial field (0: start from zero).
        init_modes: ``K >= 1`` sine modes per axis in the initial field.
        policy: ``"cnn"`` (the paper's), ``"affine"``, a feedback ``u = K h + b`` on the whole
            field (:class:`~stso_jax.policies.MLP` without hidden layers), or ``"modal"``, an
            MLP on the field's lowest sine modes (:class:`~stso_jax.policies.ModalMLP`).
        modes: sine modes per axis the modal policy sees (1 to ``n``).
        hidden: hidden layer widths of the modal policy's MLP.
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

    grid_axes: typing.ClassVar[int] = 2
    n: int = 25
    length: float = 1.0
    diffusivity: float = 0.1
    regions: tuple[tuple[float, float, float, float, float], ...] = DEFAULT_REGIONS
    init_amplitude: float = 0.3
    init_modes: int = 3
    policy: str = "modal"
    modes: int = 8
    hidden: tuple[int, ...] = (64, 64)
    features: tuple[int, int] = (2, 4)
    strides: tuple[int, int] = (2, 1)
    use_time: bool = True
    solver: str = "auto"
    cnn_stencil: bool = True
    rho: float = 100.0
    n_actuators: int = 5
    actuator_width: float = 0.08
    init_low: float = 0.0
    init_high: float = 1.0

    def __post_init__(self):
        super().__post_init__()
        _checks.positive_int("n", self.n, minimum=8)
        _checks.positive_fields(self, "length", "diffusivity")
        _checks.non_negative("init_amplitude", self.init_amplitude)
        _checks.positive_int("init_modes", self.init_modes)
        check_regions(self.regions, n_axes=2)
        for name in ("features", "strides"):
            values = getattr(self, name)
            if not isinstance(values, tuple) or len(values) != 2:
                raise ValueError(f"{name} must be two integers >= 1, got {values!r}")
            for value in values:
                _checks.positive_int(name, value)
        _checks.one_of("policy", self.policy, POLICIES)
        _checks.bounded_int("modes", self.modes, 1, self.n)
        check_widths("hidden", self.hidden)
        _checks.one_of("solver", self.solver, SOLVERS)
        _checks.flags(self, "use_time", "cnn_stencil")


def plot(problem, evaluation, figures_dir):
    """``stso plot`` hook: contours at t = 0, T/2, T (:mod:`stso_jax.plotting.fields_2d`)."""
    return stso.plotting.heat2d_figures(problem, evaluation, figures_dir)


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


@register_problem(
    "heat2d",
    description="2D stochastic heat equation: four outer regions to 1, the centre to 0.5 "
    "(paper §8.1)",
    train_defaults={
        "iterations": 1000,
        "rollouts": 100,
        "estimator": "direct",
        "lr_schedule": "cosine_actuators",
    },
    plot=plot,
    metrics=region_metrics,
)
def build(config: Heat2DConfig) -> stso.Problem:
    """The heat2d :class:`~stso_jax.problem.Problem` for ``config``."""
    a = config.length
    grid = stso.Grid2D(config.n, config.n, a, a, "dirichlet")
    initial = (
        stso.RandomSineField(grid, config.init_amplitude, config.init_modes)
        if config.init_amplitude > 0
        else None
    )
    spde = stso.HeatEquation(
        grid, config.dt, diffusivity=config.diffusivity, initial=initial, solver=config.solver
    )
    regions = [
        (((x0 * a, x1 * a), (y0 * a, y1 * a)), target) for x0, x1, y0, y1, target in config.regions
    ]
    cost = stso.region_tracking_cost(grid, regions, kappa=config.kappa)
    if config.policy == "affine":
        policy = stso.MLP(config.n_actuators, hidden=(), use_time=config.use_time)
    elif config.policy == "modal":
        policy = stso.ModalMLP(
            config.n_actuators,
            shape=grid.shape,
            boundaries=tuple(grid.boundaries),
            modes=(config.modes, config.modes),
            hidden=tuple(config.hidden),
            use_time=config.use_time,
        )
    else:
        policy = stso.CNN(
            config.n_actuators,
            features=tuple(config.features),
            strides=tuple(config.strides),
            use_time=config.use_time,
            stencil=config.cnn_stencil,
        )
    return stso.Problem(
        spde,
        config.gaussian_actuation(grid, a),
        policy,
        cost,
        horizon=config.horizon,
        rho=config.rho,
        name="heat2d",
    )
