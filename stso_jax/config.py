"""Configs as frozen dataclasses: the training config, and the machinery every config shares.

A config is a frozen dataclass whose fields are typed and have defaults; it validates itself in
``__post_init__`` with a ``ValueError`` that names the field and its allowed range. The
functions here turn such dataclasses into JSON and back (:func:`to_dict`, :func:`from_dict`),
set fields by name from ``--set FIELD=VALUE`` (:func:`with_overrides`, dotted names reach nested
configs: ``optimizer.b2``), and list the fields with their types, defaults and one-line docs
(:func:`describe_fields`, what ``stso show`` prints).

This module and :class:`TrainConfig` import no JAX, so the command line can read and check a
config, and answer ``--help``, ``stso list`` and ``stso show``, without starting it.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import re
import types
import typing
from typing import Any

from stso_jax import _checks

ESTIMATORS = ("direct", "pathwise", "likelihood_ratio", "naive")
LR_SCHEDULES = ("constant", "cosine", "cosine_actuators")
DEFAULT_ESTIMATOR = "direct"
SNAP_MODES = ("virtual", "round", "none")
# Training keys fold in the iteration (a uint32) and the rollout index; seeds go to
# jax.random.key (a signed 64-bit integer).
MAX_SEED = _checks.MAX_SEED
MAX_STARTS = 64  # initial designs a run may screen
MAX_ITERATIONS = 2**31 - 1
BASELINES = ("lqr",)  # what stso eval --baseline compares a design with
# the registered problems the "lqr" baseline takes (linear-quadratic), as messages name them
LQ_PROBLEMS = "heat1d, heat2d, eb1d, cdr1d, heat3d at n <= 12"


@dataclasses.dataclass(frozen=True)
class OptimizerConfig:
    """Adam per parameter group of the design, the grid snap of positions, the width floor.

    Attributes:
        policy_lr: policy learning rate (>= 0; 0 freezes the policy).
        position_lr: actuator position learning rate, length units per step (>= 0; 0 freezes).
        width_lr: actuator width learning rate (>= 0; 0 freezes the widths).
        snap: grid snap of positions: ``virtual`` (a continuous shadow position, the paper's
            §6.3), ``round`` (round after each step) or ``none``.
        min_width: smallest actuator width (> 0), null for half the smallest grid spacing.
        b1: Adam's first-moment decay rate, in [0, 1).
        b2: Adam's second-moment decay rate, in [0, 1).
        learning_rates: learning rates of actuator parameters other than position and width,
            by name (an actuation of one's own declares them; each >= 0).
        grad_clip: scale each trained parameter group's gradient down to at most this
            multiple of the median norm of its last 16 gradients before Adam sees it (>= 1;
            null: no clipping; a group's first 8 finite gradients pass as they are), a guard
            against the rare gradient estimate thousands of times the usual
            (stso_jax.optim.clip_to_running_norm).
    """

    policy_lr: float = 1e-3
    position_lr: float = 1e-2
    width_lr: float = 0.0
    snap: str = "virtual"
    min_width: float | None = None
    b1: float = 0.9
    b2: float = 0.999
    learning_rates: dict[str, float] = dataclasses.field(default_factory=dict)
    grad_clip: float | None = None

    def __hash__(self):  # learning_rates is a dict: hash its items
        values = dataclasses.asdict(self)
        values["learning_rates"] = tuple(sorted(self.learning_rates.items()))
        return hash(tuple(values.items()))

    def __post_init__(self):
        _checks.non_negative_fields(self, "policy_lr", "position_lr", "width_lr")
        _checks.one_of("snap", self.snap, SNAP_MODES)
        if self.min_width is not None:
            _checks.positive("min_width", self.min_width)
        for name in ("b1", "b2"):
            value = getattr(self, name)
            if not _checks.is_real(value) or not 0.0 <= value < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {value!r}")
        if not isinstance(self.learning_rates, dict):
            raise ValueError(f"learning_rates must be an object, got {self.learning_rates!r}")
        for name, value in self.learning_rates.items():
            _checks.non_negative(f"learning_rates.{name}", value)
        if self.grad_clip is not None and not (
            _checks.is_real(self.grad_clip) and 1.0 <= self.grad_clip < math.inf
        ):
            raise ValueError(
                f"grad_clip must be a finite number in [1, inf) or null, got {self.grad_clip!r}"
            )


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Training hyper-parameters shared by every problem (each problem overrides defaults).

    Attributes:
        iterations: optimisation steps (>= 1).
        rollouts: rollouts per step (>= 1; split over the devices, so a multiple of their
            count).
        seed: integer seed of the run (0 to 2^63 - 1); the keys of initialisation, training,
            validation and evaluation are disjoint streams derived from it.
        estimator: gradient estimator: ``direct`` (backpropagation of mean(J + P/2)),
            ``pathwise`` or ``likelihood_ratio`` (the paper's), ``naive`` (diverges; kept to
            show why).
        optimizer: learning rates, Adam's decay rates, grid snap and width floor.
        max_skips: how many times the guard against bad updates may intervene (undo or skip
            an update, halving the learning rates) with no update kept in between before the
            run stops (>= 0; 0 stops at the first).
        max_cost_jump: the guard undoes the update that made a design whose mean training
            state cost exceeds this multiple of its running average (> 1; null: only
            non-finite losses and gradients count as bad).
        lr_recovery: after the guard halved the learning rates they grow back by this factor
            per accepted update, up to their configured values (>= 1; 1 keeps them reduced).
        lr_schedule: ``constant`` learning rates; ``cosine``: every rate times
            ``(1 + cos(pi i / iterations)) / 2`` at iteration ``i``, from its value down to 0
            at the end, so the last iterations average out the gradient noise instead of
            jittering the design; ``cosine_actuators``: only the actuator parameters' rates,
            so that positions settle on the node their mean gradient points to while the
            policy trains at its full rate. Both depend on ``iterations``, which a resumed run
            with a cosine schedule therefore may not change.
        remat: recompute each time step in the backward pass (memory O(steps x state)).
        devices: devices to split the rollouts over (>= 1), null for the largest count the
            machine has that divides ``rollouts``.
        eval_every: iterations between validation evaluations during training (>= 0; 0 for
            none).
        eval_rollouts: rollouts of each held-out evaluation (>= 1).
        checkpoint_every: iterations between checkpoints (>= 1).
        keep_checkpoints: recent checkpoints kept besides the best (>= 1).
        starts: initial designs screened before the run (1 to 64; 1: the seed's initial
            design, no screening). Each trains ``start_iterations`` iterations on the run's
            own noise, and the run starts again from the initial design of the one with the
            lowest mean training state cost over the second half of them, a guard against
            the local optima of actuator placement (docs/concepts.md).
        start_iterations: iterations of each start's screening (1 to ``iterations`` when
            ``starts`` > 1).
    """

    iterations: int = 400
    rollouts: int = 200
    seed: int = 0
    estimator: str = DEFAULT_ESTIMATOR
    optimizer: OptimizerConfig = dataclasses.field(default_factory=OptimizerConfig)
    max_skips: int = 5
    max_cost_jump: float | None = 10.0
    lr_recovery: float = 1.05
    lr_schedule: str = "constant"
    remat: bool = True
    devices: int | None = None
    eval_every: int = 0
    eval_rollouts: int = 1000
    checkpoint_every: int = 50
    keep_checkpoints: int = 3
    starts: int = 1
    start_iterations: int = 100

    def __post_init__(self):
        _checks.bounded_int("iterations", self.iterations, 1, MAX_ITERATIONS)
        _checks.positive_int("rollouts", self.rollouts)
        _checks.run_seed("seed", self.seed)
        _checks.one_of("estimator", self.estimator, ESTIMATORS)
        if not isinstance(self.optimizer, OptimizerConfig):
            raise ValueError(f"optimizer must be an OptimizerConfig, got {self.optimizer!r}")
        _checks.positive_int("max_skips", self.max_skips, minimum=0)
        if self.max_cost_jump is not None and not (
            _checks.is_real(self.max_cost_jump) and 1.0 < self.max_cost_jump < math.inf
        ):
            raise ValueError(
                f"max_cost_jump must be a number > 1 or null, got {self.max_cost_jump!r}"
            )
        if not (_checks.is_real(self.lr_recovery) and 1.0 <= self.lr_recovery < math.inf):
            raise ValueError(f"lr_recovery must be a number >= 1, got {self.lr_recovery!r}")
        _checks.flag("remat", self.remat)
        if self.devices is not None:
            _checks.positive_int("devices", self.devices)
            _checks.split_over_devices(self.rollouts, self.devices)  # before any build
        _checks.positive_int("eval_every", self.eval_every, minimum=0)
        _checks.positive_int("eval_rollouts", self.eval_rollouts)
        _checks.positive_int("checkpoint_every", self.checkpoint_every)
        _checks.positive_int("keep_checkpoints", self.keep_checkpoints)
        _checks.one_of("lr_schedule", self.lr_schedule, LR_SCHEDULES)
        _checks.bounded_int("starts", self.starts, 1, MAX_STARTS)
        if self.starts > 1:
            try:
                _checks.bounded_int("start_iterations", self.start_iterations, 1, self.iterations)
            except ValueError as error:
                raise ValueError(
                    f"{error} (a screened start runs at most the run's iterations): lower it "
                    "(--set start_iterations=N) or screen no starts (--set starts=1)"
                ) from None
        else:
            _checks.positive_int("start_iterations", self.start_iterations)


# -- JSON round trip ------------------------------------------------------------------------


def to_dict(config) -> dict:
    """A config dataclass as a JSON-ready dict (nested configs become dicts, tuples lists when
    dumped)."""
    return dataclasses.asdict(config)


def from_dict(config_type: type, data: dict):
    """Rebuild ``config_type`` from :func:`to_dict` output (JSON lists become tuples).

    Values are checked against the field annotations (:func:`coerce_field`), then the dataclass
    validates ranges itself; both raise ``ValueError`` naming the field. Fields left out take
    their defaults.
    """
    if not isinstance(data, dict):
        raise ValueError(f"{config_type.__name__} must be a JSON object, got {data!r}")
    known = {f.name for f in dataclasses.fields(config_type)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(
            f"unknown {config_type.__name__} field(s) {', '.join(map(str, unknown))}; "
            f"known: {', '.join(sorted(known))}"
        )
    hints = typing.get_type_hints(config_type)
    return config_type(**{k: coerce_field(k, hints.get(k, Any), v) for k, v in data.items()})


def missing_fields(config_type: type, data: dict, prefix: str = "") -> dict[str, Any]:
    """``{dotted field name: default}`` of the fields of ``config_type`` that ``data`` (as
    :func:`from_dict` reads it) leaves out, nested configs included: the values a config file
    written before those fields existed silently takes from today's defaults."""
    if not isinstance(data, dict):
        return {}
    hints = typing.get_type_hints(config_type)
    out = {}
    for field in dataclasses.fields(config_type):
        name = prefix + field.name
        hint = hints.get(field.name)
        if field.name not in data:
            if field.default is not dataclasses.MISSING:
                out[name] = field.default
            elif field.default_factory is not dataclasses.MISSING:
                out[name] = field.default_factory()
        elif dataclasses.is_dataclass(hint) and isinstance(hint, type):
            out.update(missing_fields(hint, data[field.name], name + "."))
    return out


def coerce_field(name: str, hint, value):
    """``value`` (parsed from JSON) as the annotated type ``hint`` of field ``name``.

    Lists become tuples, an integer becomes a float where a float is expected, a dict becomes
    a nested config dataclass; a value of the wrong kind raises ``ValueError`` naming the
    field. Annotations other than ``bool``, ``int``, ``float``, ``str``, ``None``, unions,
    ``Literal[...]``, ``tuple[...]``, ``dict[...]`` and dataclasses pass the value through
    unchecked.
    """
    if hint is Any:
        return _tuples(value)
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if isinstance(value, hint):
            return value
        if not isinstance(value, dict):
            raise ValueError(
                f"{name} must be a JSON object of {hint.__name__} fields, got {value!r}"
            )
        try:
            return from_dict(hint, value)
        except ValueError as error:
            raise ValueError(f"{name}.{error}") from None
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
            else ValueError(f"{name} must be {describe_type(hint)}, got {value!r}")
        )
    if hint is type(None):
        if value is not None:
            raise ValueError(f"{name} must be null, got {value!r}")
        return None
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if not any(value == a and type(value) is type(a) for a in allowed):
            raise ValueError(
                f"{name} must be one of {', '.join(json.dumps(a) for a in allowed)}, got {value!r}"
            )
        return value
    if hint is bool:
        return _checks.flag(name, value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{name} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{name} must be a number, got {value!r}")
        return float(_checks.finite(name, value))
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{name} must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ValueError(f"{name} must be a list ({describe_type(hint)}), got {value!r}")
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce_field(name, args[0], v) for v in value)
        if args and len(args) != len(value):
            raise ValueError(f"{name} must have {len(args)} entries, got {value!r}")
        return tuple(coerce_field(name, a, v) for a, v in zip(args or [Any] * len(value), value))
    if origin is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{name} must be a JSON object ({describe_type(hint)}), got {value!r}")
        key_type, value_type = typing.get_args(hint) or (Any, Any)
        return {
            coerce_field(name, key_type, k): coerce_field(f"{name}.{k}", value_type, v)
            for k, v in value.items()
        }
    return _tuples(value)


def load_json_object(path, what: str = "config") -> dict:
    """The JSON object in file ``path``; ``ValueError`` naming the file if it cannot be read,
    is not JSON or is not an object."""
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{what} {path} cannot be read as JSON: {error}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{what} {path} must hold a JSON object, got {type(data).__name__}")
    return data


# -- overrides by field name ----------------------------------------------------------------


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


def field_paths(config_type: type, prefix: str = "") -> list[str]:
    """Dotted names of every leaf field of a (nested) config dataclass, in declaration order."""
    hints = typing.get_type_hints(config_type)
    paths = []
    for field in dataclasses.fields(config_type):
        hint = hints.get(field.name)
        if dataclasses.is_dataclass(hint) and isinstance(hint, type):
            paths += field_paths(hint, f"{prefix}{field.name}.")
        else:
            paths.append(prefix + field.name)
    return paths


def nested_paths(config_type: type) -> set[str]:
    """Dotted names of the nested configs of a config dataclass (``optimizer``), as
    :func:`field_paths` names their fields."""
    return {
        ".".join(parts[:i])
        for parts in (p.split(".") for p in field_paths(config_type))
        for i in range(1, len(parts))
    }


def resolve_path(config_type: type, name: str) -> str | None:
    """The dotted field path ``name`` means in ``config_type``: itself if it is a field (a leaf
    or a nested config, ``optimizer``), else the one leaf whose last part is ``name``
    (``policy_lr`` -> ``optimizer.policy_lr``); None if there is none or more than one."""
    paths = field_paths(config_type)
    if name in paths or name in nested_paths(config_type):
        return name
    matches = [p for p in paths if p.rsplit(".", 1)[-1] == name]
    return matches[0] if len(matches) == 1 else None


def did_you_mean(name: str, paths: list[str]) -> str:
    """`` (did you mean 'kappa'?)`` for the field path, or last part of one, closest to the
    misspelt ``name``; empty if none is close."""
    close = difflib.get_close_matches(name, [*paths, *(p.rsplit(".", 1)[-1] for p in paths)], 1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def with_overrides(config, overrides: dict[str, Any]):
    """``config`` with fields set by dotted path (as :func:`resolve_path` reads them).

    Raises ``ValueError`` naming the field for an unknown name, a value of the wrong kind or
    one out of range.
    """
    values = to_dict(config)
    for name, value in overrides.items():
        path = resolve_path(type(config), name)
        if path is None:
            paths = field_paths(type(config))
            raise ValueError(
                f"unknown field {name!r}{did_you_mean(name, paths)}; "
                f"{type(config).__name__} fields: {', '.join(paths)}"
            )
        *parents, leaf = path.split(".")
        target = values
        for part in parents:
            target = target[part]
        nested = path in nested_paths(type(config))  # a nested config, not a dict field
        if nested and isinstance(target[leaf], dict) and isinstance(value, dict):
            target[leaf] = {**target[leaf], **value}  # the nested config's fields given
        else:
            target[leaf] = value
    return from_dict(type(config), values)


# -- descriptions (stso show) ---------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class FieldInfo:
    """One leaf field of a config: dotted ``name``, ``type`` as text, ``default`` value and the
    one-line ``doc`` from the class docstring's ``Attributes:`` section."""

    name: str
    type: str
    default: Any
    doc: str


def describe_fields(config, prefix: str = "") -> list[FieldInfo]:
    """Every leaf field of the config instance ``config`` with its current value as default."""
    config_type = type(config)
    hints = typing.get_type_hints(config_type)
    docs = attribute_docs(config_type)
    out = []
    for field in dataclasses.fields(config_type):
        hint = hints.get(field.name, Any)
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(hint) and isinstance(hint, type):
            out += describe_fields(value, f"{prefix}{field.name}.")
        else:
            out.append(
                FieldInfo(prefix + field.name, describe_type(hint), value, docs.get(field.name, ""))
            )
    return out


def attribute_docs(config_type: type) -> dict[str, str]:
    """``{field: text}`` from the ``Attributes:`` sections of the class's docstring and its
    bases' (Google style; ``a, b: text`` documents both; continuation lines are joined; a
    class's own text wins over its bases')."""
    out: dict[str, str] = {}
    for cls in reversed(config_type.__mro__):
        if "__doc__" in cls.__dict__ and dataclasses.is_dataclass(cls):
            out.update(_attribute_section(cls.__doc__ or ""))
    return out


def _attribute_section(doc: str) -> dict[str, str]:
    lines = doc.splitlines()
    out: dict[str, str] = {}
    inside, current, indent = False, None, None
    for line in lines:
        stripped = line.strip()
        if stripped == "Attributes:":
            inside, current, indent = True, None, None
            continue
        if not inside:
            continue
        if not stripped:
            current = None
            continue
        this_indent = len(line) - len(line.lstrip())
        if indent is None:
            indent = this_indent
        if this_indent < indent:
            break
        match = re.match(r"^([\w, ]+):\s*(.*)$", stripped)
        if this_indent == indent and match:
            names = [n.strip() for n in match.group(1).split(",")]
            current = names
            for n in names:
                out[n] = match.group(2)
        elif current is not None:
            for n in current:
                out[n] = f"{out[n]} {stripped}".strip()
    return out


def describe_type(hint) -> str:
    """A short text for a type annotation (``int``, ``float | None``, ``tuple[int, ...]``)."""
    if hint is type(None):
        return "null"
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return " | ".join(describe_type(a) for a in typing.get_args(hint))
    if origin is typing.Literal:
        return " | ".join(json.dumps(a) for a in typing.get_args(hint))
    if origin is not None:
        args = ", ".join(
            "..." if a is Ellipsis else describe_type(a) for a in typing.get_args(hint)
        )
        return f"{getattr(origin, '__name__', str(origin))}[{args}]"
    return getattr(hint, "__name__", None) or str(hint)


def _tuples(value):
    if isinstance(value, list | tuple):
        return tuple(_tuples(v) for v in value)
    if isinstance(value, dict):
        return {k: _tuples(v) for k, v in value.items()}
    return value
