"""What can refuse a run before anything is compiled: the problem's type, a problem config
of the right class, the memory a training step and the design need."""

from __future__ import annotations

import dataclasses
import inspect
import math
import pathlib

import jax

from stso_jax.config import TrainConfig
from stso_jax.problem import Problem


def check_problem(problem, what: str) -> None:
    if not isinstance(problem, Problem):
        raise ValueError(f"{what} must return a stso_jax.Problem, got {type(problem).__name__}")


def check_memory(problem: Problem, config: TrainConfig) -> None:
    """``ValueError`` if the states a training step keeps for its backward pass (with remat:
    the state and the noise increment of every step of every rollout; without it several
    times more), or the design with its gradient and Adam's two moments, clearly exceed the
    memory this machine has free."""
    available = available_memory()
    if available is None:
        return
    try:
        shapes = jax.eval_shape(problem.init_design, jax.random.key(0))  # nothing allocated
    except Exception:  # an actuation of one's own that initialises on the host: not traced
        shapes = {}
    numbers = sum(math.prod(leaf.shape) for leaf in jax.tree.leaves(shapes))
    if 4 * numbers * 4 > 0.9 * available:  # float32: design, gradient, two moments
        raise ValueError(
            f"the design has {numbers:.3g} parameters (policy and actuators), about "
            f"{16 * numbers / 2**30:.3g} GiB with its gradient and optimiser state, more than "
            f"the {available / 2**30:.1f} GiB this machine has free: a smaller policy (hidden, "
            "features) or fewer actuators"
        )
    n = config.rollouts
    per_step = math.prod(problem.spde.state_shape) + math.prod(problem.spde.noise_shape)
    factor = 1 if config.remat else 4
    needed = factor * n * problem.n_steps * per_step * 4  # float32 bytes
    if needed > 0.9 * available:
        raise ValueError(
            f"rollouts={n} needs about {needed / 2**30:.3g} GiB for the states a training step "
            f"keeps ({problem.n_steps} steps x {per_step} numbers per rollout), more than the "
            f"{available / 2**30:.1f} GiB this machine has free: lower rollouts or the horizon"
        )


def available_memory() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def as_config(value, config_type: type):
    """``value`` as a ``config_type``. The class of one's own problem file may come from
    another import of that file (``import lab`` in a script, ``"lab.py:build"`` through the
    library, an edited file imported again): a dataclass of the same name and fields, defined
    in the same file, is taken field by field."""
    if isinstance(value, config_type):
        return value
    kind = type(value)
    same = (
        dataclasses.is_dataclass(value)
        and not isinstance(value, type)
        and kind.__qualname__ == config_type.__qualname__
        and defined_in(kind) is not None
        and defined_in(kind) == defined_in(config_type)
        and [f.name for f in dataclasses.fields(value)]
        == [f.name for f in dataclasses.fields(config_type)]
    )
    if same:
        return config_type(**{f.name: getattr(value, f.name) for f in dataclasses.fields(value)})
    wanted = f"{config_type.__name__} (of {defined_in(config_type) or config_type.__module__})"
    got = f"{kind.__name__} (of {defined_in(kind) or kind.__module__})"
    if kind.__qualname__ == config_type.__qualname__ and dataclasses.is_dataclass(value):
        got += ", with other fields" if defined_in(kind) == defined_in(config_type) else ""
    raise ValueError(f"problem_config must be a {wanted}, got a {got}")


def defined_in(kind: type) -> str | None:
    """The resolved file a class was defined in, or None."""
    try:
        file = inspect.getsourcefile(kind)
    except TypeError:
        return None
    return None if file is None else str(pathlib.Path(file).resolve())
