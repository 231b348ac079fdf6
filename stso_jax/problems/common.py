"""Config pieces the problems share: the task's time and temperature, the Gaussian actuators, the
process noise, the MLP policy, and the checks of target regions.

A problem config inherits the pieces it has and redeclares a field to change its default::

    @dataclasses.dataclass(frozen=True)
    class MyConfig(ActuatorFields, MLPFields, TaskFields):
        n_points: int = 64
        dt: float = 0.005      # TaskFields' field with another default

Each piece validates its own fields in ``__post_init__`` and calls the next one's, so a
subclass that adds checks calls ``super().__post_init__()``. ``stso show`` reads the field docs
from the ``Attributes:`` sections of the class and its bases.
"""

from __future__ import annotations

import dataclasses
import typing

import stso_jax as stso
from stso_jax import _checks
from stso_jax.placement import PLACEMENTS, even_count


class _Validated:
    def __post_init__(self):
        pass


@dataclasses.dataclass(frozen=True)
class TaskFields(_Validated):
    """Horizon, time step, temperature and cost weight of a control task.

    Attributes:
        horizon: final time ``T`` (> 0), a whole number of steps.
        dt: time step (> 0), the control and cost interval.
        rho: inverse temperature (> 0); the noise enters as ``rho^{-1/2} dW``.
        kappa: state cost weight (> 0).
    """

    horizon: float = 1.0
    dt: float = 0.01
    rho: float = 1.0
    kappa: float = 1000.0

    def __post_init__(self):
        super().__post_init__()
        _checks.positive_fields(self, "horizon", "dt", "rho", "kappa")
        _checks.whole_steps(self.horizon, self.dt)  # said before the problem is built

    def problem(self, spde, actuation, policy, cost, *, name: str):
        """The :class:`~stso_jax.problem.Problem` of these pieces over this horizon and
        temperature."""
        return stso.Problem(
            spde, actuation, policy, cost, horizon=self.horizon, rho=self.rho, name=name
        )


@dataclasses.dataclass(frozen=True)
class ActuatorFields(_Validated):
    """Gaussian actuators, sizes as fractions of the domain.

    Attributes:
        n_actuators: number of actuators N (>= 1).
        actuator_width: initial Gaussian width, fraction of the domain length (> 0).
        actuator_gain: scale on the policy output, ``u = gain * policy(X)`` (> 0).
        init_low, init_high: initial positions uniform in ``[init_low, init_high]`` times
            the domain length, per axis (0 <= init_low <= init_high <= 1).
        placement: initial positions ``"random"`` (uniform in the box above) or ``"even"``
            (centres of equal segments of the whole domain, as controlgym places its fixed
            actuators; ``n_actuators`` a square or cube on a 2D or 3D grid). With
            ``position_lr=0`` the even placement is the fixed-actuator baseline.
    """

    n_actuators: int = 4
    actuator_width: float = 0.05
    actuator_gain: float = 10.0
    init_low: float = 0.4
    init_high: float = 0.6
    placement: str = "random"
    #: the axes of the problem's grid (not a field): the even placement's lattice is checked
    #: with the config, before the problem is built
    grid_axes: typing.ClassVar[int] = 1

    def __post_init__(self):
        super().__post_init__()
        _checks.positive_int("n_actuators", self.n_actuators)
        _checks.positive_fields(self, "actuator_width", "actuator_gain")
        _checks.init_box(self.init_low, self.init_high)
        _checks.one_of("placement", self.placement, PLACEMENTS)
        if self.placement == "even" and self.grid_axes > 1:
            even_count(self.grid_axes, self.n_actuators)

    def gaussian_actuation(self, grid, length: float, **options):
        """The :class:`~stso_jax.actuation.GaussianActuation` these fields describe on
        ``grid`` (domain length ``length``, the unit of ``actuator_width``)."""
        return stso.GaussianActuation(
            grid,
            self.n_actuators,
            gain=self.actuator_gain,
            width=self.actuator_width * length,
            init_low=self.init_low,
            init_high=self.init_high,
            placement=self.placement,
            **options,
        )


@dataclasses.dataclass(frozen=True)
class NoiseFields(_Validated):
    """White or spatially coloured (Q-Wiener) process noise.

    Attributes:
        noise_alpha: null for white (cylindrical) noise; a number ``alpha >= 0`` for Q-Wiener
            noise with covariance eigenvalues ``q_k = (1 + lambda_k / lambda_1)^(-alpha)`` in
            the grid's transform basis (``lambda_k`` those of ``-Δ``; docs/concepts.md,
            "Coloured noise").
    """

    noise_alpha: float | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.noise_alpha is not None:
            _checks.non_negative("noise_alpha", self.noise_alpha)

    def with_noise(self, spde):
        """``spde`` driven by the noise these fields describe (itself for white noise)."""
        if self.noise_alpha is None:
            return spde
        covariance = stso.SpectralCovariance.power_law(spde.grid, self.noise_alpha)
        return spde.with_noise_covariance(covariance)


def check_widths(name: str, widths) -> None:
    """``ValueError`` naming ``name`` unless ``widths`` is a tuple of integers >= 1 (a
    network's hidden layer widths)."""
    if not isinstance(widths, tuple):
        raise ValueError(f"{name} must be a list of layer widths, got {widths!r}")
    for width in widths:
        _checks.positive_int(name, width)


@dataclasses.dataclass(frozen=True)
class MLPFields(_Validated):
    """An MLP feedback policy.

    Attributes:
        hidden: MLP hidden layer widths (each >= 1).
        use_time: give the policy ``t / T`` as an extra input (a time-varying feedback).
        zero_init_output: start from a zero output layer, so the first iteration's controls
            are 0 (the uncontrolled system) instead of a random feedback.
    """

    hidden: tuple[int, ...] = (64, 64)
    use_time: bool = False
    zero_init_output: bool = False

    def __post_init__(self):
        super().__post_init__()
        check_widths("hidden", self.hidden)
        _checks.flags(self, "use_time", "zero_init_output")

    def mlp(self, n_outputs: int):
        """The :class:`~stso_jax.policies.MLP` these fields describe."""
        return stso.MLP(
            n_outputs,
            hidden=tuple(self.hidden),
            use_time=self.use_time,
            zero_init_output=self.zero_init_output,
        )


@dataclasses.dataclass(frozen=True)
class ZooFields(ActuatorFields, NoiseFields, MLPFields, TaskFields):
    """What every zoo problem (ks1d, allen_cahn1d, ..., heat3d) is made of: a task, white or
    coloured noise, an MLP policy of the whole state and Gaussian actuators."""

    def problem(self, spde, cost, *, length: float, name: str):
        """The :class:`~stso_jax.problem.Problem` of ``spde`` (under these fields' noise) and
        ``cost``, with these fields' actuators (sized in units of ``length``), MLP, horizon and
        ``rho``."""
        return stso.Problem(
            self.with_noise(spde),
            self.gaussian_actuation(spde.grid, length),
            self.mlp(self.n_actuators),
            cost,
            horizon=self.horizon,
            rho=self.rho,
            name=name,
        )


@dataclasses.dataclass(frozen=True)
class LineFields(_Validated):
    """A 1D domain ``[0, a]``.

    Attributes:
        n_points: grid nodes (>= 4).
        length: domain length ``a`` (> 0), the unit of positions and widths given as fractions.
    """

    n_points: int = 64
    length: float = 1.0

    def __post_init__(self):
        super().__post_init__()
        _checks.positive_int("n_points", self.n_points, minimum=4)
        _checks.positive("length", self.length)


@dataclasses.dataclass(frozen=True)
class LineTask(ActuatorFields, MLPFields, TaskFields, LineFields):
    """A 1D control task with Gaussian actuators and an MLP feedback (the fields of its
    bases)."""

    def line_problem(self, grid, spde, cost, *, name: str):
        """The problem of ``spde`` and ``cost`` on ``grid`` with these actuators and this
        policy."""
        actuation = self.gaussian_actuation(grid, self.length)
        return self.problem(spde, actuation, self.mlp(self.n_actuators), cost, name=name)


def interval_regions(regions, length: float) -> list:
    """``(start, end, target)`` triples in fractions of ``length`` as the
    ``((low, high), target)`` boxes of :func:`~stso_jax.cost.region_tracking_cost`."""
    return [((lo * length, hi * length), target) for lo, hi, target in regions]


def check_regions(regions, n_axes: int = 1) -> None:
    """``regions``: one or more boxes with a target, each ``(lo_0, hi_0, ..., target)`` with
    bounds as fractions of the domain, ``0 <= lo <= hi <= 1`` per axis."""
    shape = ", ".join(f"lo{k}, hi{k}" for k in range(n_axes)) + ", target"
    if not regions:
        raise ValueError(f"regions must hold at least one ({shape}) entry")
    for region in regions:
        if len(region) != 2 * n_axes + 1 or not all(
            0.0 <= region[2 * k] <= region[2 * k + 1] <= 1.0 for k in range(n_axes)
        ):
            raise ValueError(
                f"regions must be ({shape}) with 0 <= lo <= hi <= 1 per axis, got {region!r}"
            )


def check_interval(name: str, interval) -> None:
    """``interval``: ``(start, end)``, fractions of the domain, ``0 <= start < end <= 1``."""
    if len(interval) != 2 or not 0.0 <= interval[0] < interval[1] <= 1.0:
        raise ValueError(
            f"{name} must be (start, end) with 0 <= start < end <= 1, got {interval!r}"
        )
