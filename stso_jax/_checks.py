"""Input validation that runs before anything is traced or compiled.

Every check raises ``ValueError`` with a message that names the parameter and the allowed range,
so a user sees what to change instead of an XLA shape error.
"""

from __future__ import annotations

import contextlib
import math
import numbers
from collections.abc import Iterable


class InputError(ValueError):
    """Bad input to a command or a run (a config value, a path, a problem that does not
    build): the command line prints it as one line and exits with status 2."""


class NumericalError(RuntimeError):
    """A run or an evaluation went numerically bad (NaN/Inf): exit status 1."""


@contextlib.contextmanager
def as_input_error():
    """Errors of this block are bad input: a ``ValueError`` becomes an :class:`InputError`
    (the command line's exit status 2)."""
    try:
        yield
    except InputError:
        raise
    except ValueError as error:
        raise InputError(str(error)) from error


def positive(name: str, value: float) -> float:
    """Return ``value`` if it is a finite number > 0, else raise naming ``name``."""
    if not is_real(value) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


def finite(name: str, value: float) -> float:
    """Return ``value`` if it is a finite real number (not a bool), else raise naming ``name``."""
    try:
        ok = is_real(value) and math.isfinite(value)
    except OverflowError:  # an integer beyond a float's range
        ok = False
    if not ok:
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return value


def dt_limit(dt, limit: float, reason: str) -> float:
    """``dt`` if it is a finite number in ``(0, limit]``, else raise naming ``dt``, the limit
    and ``reason`` (what sets it)."""
    dt = float(positive("dt", dt))
    if dt > limit:
        raise ValueError(f"dt must be <= {reason} = {limit:.6g}, got {dt}")
    return dt


def positive_fields(config, *names: str) -> None:
    """Each field ``names`` of ``config`` is a finite number > 0 (``ValueError`` naming it)."""
    for name in names:
        positive(name, getattr(config, name))


def non_negative_fields(config, *names: str) -> None:
    """Each field ``names`` of ``config`` is a finite number >= 0 (``ValueError`` naming it)."""
    for name in names:
        non_negative(name, getattr(config, name))


def flag(name: str, value: bool) -> bool:
    """Return ``value`` if it is a bool, else raise naming ``name``."""
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be true or false, got {value!r}")
    return value


def flags(config, *names: str) -> None:
    """Each field ``names`` of ``config`` is a bool (``ValueError`` naming it)."""
    for name in names:
        flag(name, getattr(config, name))


def non_negative(name: str, value: float) -> float:
    """Return ``value`` if it is a finite number >= 0, else raise naming ``name``."""
    if not is_real(value) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return value


def positive_int(name: str, value: int, minimum: int = 1) -> int:
    """Return ``value`` if it is an integer >= ``minimum``, else raise naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def bounded_int(name: str, value: int, low: int, high: int) -> int:
    """Return ``value`` if it is an integer in ``[low, high]``, else raise naming ``name``."""
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Integral)
        or not low <= value <= high
    ):
        raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
    return int(value)


#: The largest seed of a run: it goes to ``jax.random.key`` (a signed 64-bit integer).
MAX_SEED = 2**63 - 1


def run_seed(name: str, value: int) -> int:
    """A run's seed: an integer in [0, :data:`MAX_SEED`]."""
    return bounded_int(name, value, 0, MAX_SEED)


def eval_seed(name: str, value: int) -> int:
    """An evaluation stream's seed: an integer in [0, 2**32 - 1] (it is folded into the run's
    key as a uint32)."""
    return bounded_int(name, value, 0, 2**32 - 1)


def split_over_devices(n_rollouts: int, n_devices: int, name: str = "rollouts") -> None:
    """``ValueError`` naming ``name`` unless ``n_rollouts`` divides evenly over ``n_devices``."""
    if n_rollouts % n_devices:
        raise ValueError(
            f"{name} must be a multiple of the number of devices ({n_devices}), got {n_rollouts}"
        )


def whole_steps(horizon: float, dt: float) -> int:
    """The number of steps ``dt`` in ``horizon``; ``ValueError`` unless it is a whole number
    (>= 1) to 1e-9 relative."""
    n_steps = round(horizon / dt)
    if n_steps < 1 or abs(n_steps * dt - horizon) > 1e-9 * horizon:
        raise ValueError(f"horizon must be a whole number (>= 1) of steps dt={dt}, got {horizon}")
    return n_steps


def one_of(name: str, value: str, allowed: Iterable[str]) -> str:
    """Return ``value`` if it is one of ``allowed``, else raise naming ``name``."""
    allowed = tuple(allowed)
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, allowed))}; got {value!r}")
    return value


def shape(name: str, actual: tuple[int, ...], expected: tuple[int, ...]) -> None:
    """Raise naming ``name`` unless ``actual == expected``."""
    if tuple(actual) != tuple(expected):
        raise ValueError(f"{name} must have shape {tuple(expected)}, got {tuple(actual)}")


def init_box(low: float, high: float) -> None:
    """Raise unless ``0 <= init_low <= init_high <= 1`` (an initial-position box as fractions
    of the domain), naming the offending field."""
    for name, value in (("init_low", low), ("init_high", high)):
        if getattr(value, "shape", None) == () and hasattr(value, "item"):
            value = value.item()  # a 0-d array (np.array(0.2), a jnp scalar)
        if not is_real(value) or not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be in [0, 1] (a fraction of the domain), got {value!r}")
    if low > high:
        raise ValueError(f"init_low must be <= init_high, got {low} > {high}")


def is_real(value: object) -> bool:
    """A real number that is not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)
