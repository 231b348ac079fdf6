"""The training configuration: how long, how many rollouts, which estimator, which rates.

A problem's physical and task parameters live in its own config dataclass
(:mod:`stso_jax.problems`); this one is shared by every problem, and each registered problem
overrides its defaults (``ProblemEntry.train_defaults``). :class:`RunConfig` is the two
together with the problem's name — a run's ``config.json`` — and the helpers below turn config
dataclasses into JSON and back and apply ``--set FIELD=VALUE`` overrides by field name.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import types
import typing
from typing import Any

from stso_jax import _checks
from stso_jax.loss import DEFAULT_ESTIMATOR, ESTIMATORS
from stso_jax.optim import SNAP_MODES, OptimizerConfig


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Training hyper-parameters, validated at construction.

    Attributes:
        iterations: optimisation steps K (>= 1).
        rollouts: rollouts per step R (>= 1; a multiple of the device count).
        seed: integer seed of the run; training, evaluation and initialisation keys are
            disjoint streams derived from it.
        estimator: ``pathwise``, ``likelihood_ratio``, ``naive`` or ``direct``.
        snap: ``virtual``, ``round`` or ``none`` (grid snap of actuator positions).
        policy_lr, position_lr, width_lr: Adam learning rates (>= 0; 0 freezes the group).
        min_width: smallest actuator width (> 0), None for half the grid spacing.
        remat: rematerialise each time step in the backward pass.
        devices: devices to split the rollouts over, None for all.
        eval_every: iterations between evaluations on held-out noise (0: only at the end).
        eval_rollouts: rollouts of each evaluation (>= 1).
        checkpoint_every: iterations between checkpoints (>= 1).
        keep_checkpoints: how many recent checkpoints to keep besides the best (>= 1).
    """

    iterations: int = 400
    rollouts: int = 200
    seed: int = 0
    estimator: str = DEFAULT_ESTIMATOR
    snap: str = "virtual"
    policy_lr: float = 1e-3
    position_lr: float = 1e-2
    width_lr: float = 0.0
    min_width: float | None = None
    remat: bool = True
    devices: int | None = None
    eval_every: int = 0
    eval_rollouts: int = 1000
    checkpoint_every: int = 50
    keep_checkpoints: int = 3

    def __post_init__(self):
        _checks.positive_int("iterations", self.iterations)
        _checks.positive_int("rollouts", self.rollouts)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        _checks.one_of("estimator", self.estimator, ESTIMATORS)
        _checks.one_of("snap", self.snap, SNAP_MODES)
        if self.devices is not None:
            _checks.positive_int("devices", self.devices)
        if (
            isinstance(self.eval_every, bool)
            or not isinstance(self.eval_every, int)
            or (self.eval_every < 0)
        ):
            raise ValueError(f"eval_every must be an integer >= 0, got {self.eval_every!r}")
        _checks.positive_int("eval_rollouts", self.eval_rollouts)
        _checks.positive_int("checkpoint_every", self.checkpoint_every)
        _checks.positive_int("keep_checkpoints", self.keep_checkpoints)
        _ = self.optimizer  # validates the learning rates and min_width

    @property
    def optimizer(self) -> OptimizerConfig:
        """The optimiser part of this config."""
        return OptimizerConfig(
            policy_lr=self.policy_lr,
            position_lr=self.position_lr,
            width_lr=self.width_lr,
            snap=self.snap,
            min_width=self.min_width,
        )


# -- JSON round trip and overrides ----------------------------------------------------------


def config_to_dict(config) -> dict:
    """A config dataclass as a JSON-ready dict (tuples become lists when dumped)."""
    return dataclasses.asdict(config)


def config_from_dict(config_type: type, data: dict):
    """Rebuild ``config_type`` from :func:`config_to_dict` output (JSON lists become tuples).

    Values are checked against the field annotations (see :func:`coerce_field`), then the
    dataclass validates ranges itself; both raise ``ValueError`` naming the field.
    """
    if not isinstance(data, dict):
        raise ValueError(f"{config_type.__name__} must be a JSON object, got {data!r}")
    known = {f.name for f in dataclasses.fields(config_type)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(
            f"unknown {config_type.__name__} field(s) {', '.join(unknown)}; "
            f"known: {', '.join(sorted(known))}"
        )
    hints = typing.get_type_hints(config_type)
    return config_type(**{k: coerce_field(k, hints.get(k, Any), v) for k, v in data.items()})


def coerce_field(name: str, hint, value):
    """``value`` (parsed from JSON) as the annotated type ``hint`` of field ``name``.

    Lists become tuples, an integer becomes a float where a float is expected; a value of the
    wrong kind raises ``ValueError`` naming the field. Annotations other than ``bool``, ``int``,
    ``float``, ``str``, ``None``, unions and ``tuple[...]`` pass the value through unchecked.
    """
    if hint is Any:
        return _tuples(value)
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return coerce_field(name, option, value)
            except ValueError as error:
                errors.append(error)
        raise (
            errors[0]
            if len(errors) == 1
            else ValueError(f"{name} must be {_describe(hint)}, got {value!r}")
        )
    if hint is type(None):
        if value is not None:
            raise ValueError(f"{name} must be null, got {value!r}")
        return None
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{name} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{name} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{name} must be a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{name} must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ValueError(f"{name} must be a list ({_describe(hint)}), got {value!r}")
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce_field(name, args[0], v) for v in value)
        if args and len(args) != len(value):
            raise ValueError(f"{name} must have {len(args)} entries, got {value!r}")
        return tuple(coerce_field(name, a, v) for a, v in zip(args or [Any] * len(value), value))
    return _tuples(value)


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"FIELD=VALUE"`` -> ``(FIELD, value)``: VALUE parsed as JSON, else kept as a string."""
    field, sep, raw = text.partition("=")
    field = field.strip()
    if not sep or not field:
        raise ValueError(f"--set takes FIELD=VALUE, got {text!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return field, _tuples(value)


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything that defines a run: the problem's name and config, and the TrainConfig.

    ``config.json`` of a run directory is :meth:`to_dict`; ``stso train --config FILE``
    rebuilds the run from it with :meth:`load`. A problem config field that a stored run
    predates takes the value in the config type's ``LEGACY_VALUES`` (``{field: value}``, a
    class attribute), the one the run was made with, and else its default.

    Attributes:
        problem: registered problem name.
        problem_config: an instance of the problem's config dataclass.
        train: the training config.
    """

    problem: str
    problem_config: Any
    train: TrainConfig

    @classmethod
    def default(cls, problem: str) -> RunConfig:
        """The problem's default config and its registered training defaults."""
        from stso_jax import problems

        entry = problems.get(problem)
        train = config_from_dict(TrainConfig, entry.train_defaults)
        return cls(problem, entry.config_type(), train)

    def with_overrides(self, overrides: dict[str, Any]) -> RunConfig:
        """Set fields by name; each name is a field of the problem config or of TrainConfig.

        Raises ``ValueError`` naming the field for an unknown name, a value of the wrong kind
        or one out of range.
        """
        problem_fields = {f.name for f in dataclasses.fields(self.problem_config)}
        train_fields = {f.name for f in dataclasses.fields(TrainConfig)}
        problem_values = config_to_dict(self.problem_config)
        train_values = config_to_dict(self.train)
        for name, value in overrides.items():
            if name in problem_fields and name in train_fields:
                raise ValueError(f"{name} is a field of both {self.problem} and TrainConfig")
            if name in problem_fields:
                problem_values[name] = value
            elif name in train_fields:
                train_values[name] = value
            else:
                raise ValueError(
                    f"unknown field {name!r}; {self.problem} fields: "
                    f"{', '.join(sorted(problem_fields))}; training fields: "
                    f"{', '.join(sorted(train_fields))}"
                )
        return RunConfig(
            self.problem,
            config_from_dict(type(self.problem_config), problem_values),
            config_from_dict(TrainConfig, train_values),
        )

    def to_dict(self) -> dict:
        return {
            "problem": self.problem,
            "problem_config": config_to_dict(self.problem_config),
            "train_config": config_to_dict(self.train),
        }

    @classmethod
    def from_dict(cls, data: dict) -> RunConfig:
        from stso_jax import problems

        missing = [k for k in ("problem", "problem_config", "train_config") if k not in data]
        if missing:
            raise ValueError(f"run config lacks {', '.join(missing)}")
        entry = problems.get(data["problem"])
        problem_config = data["problem_config"]
        if isinstance(problem_config, dict):
            # a field added after the run was written: the value that reproduces the run
            legacy = getattr(entry.config_type, "LEGACY_VALUES", {})
            problem_config = {**legacy, **problem_config}
        return cls(
            entry.name,
            config_from_dict(entry.config_type, problem_config),
            config_from_dict(TrainConfig, data["train_config"]),
        )

    def save(self, path) -> None:
        """Write as JSON (``config.json``)."""
        text = json.dumps({**self.to_dict(), "stso_jax_version": _version()}, indent=2)
        pathlib.Path(path).write_text(text + "\n")

    @classmethod
    def load(cls, path) -> RunConfig:
        """Read a file written by :meth:`save`; ``ValueError`` if it is not a run config."""
        path = pathlib.Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise ValueError(f"config {path} cannot be read as JSON: {error}") from None
        data.pop("stso_jax_version", None)
        return cls.from_dict(data)


def _tuples(value):
    if isinstance(value, list | tuple):
        return tuple(_tuples(v) for v in value)
    if isinstance(value, dict):
        return {k: _tuples(v) for k, v in value.items()}
    return value


def _describe(hint) -> str:
    return getattr(hint, "__name__", None) or str(hint)


def _version() -> str:
    from stso_jax import __version__

    return __version__
