"""Problems registered by name, each with a one-line description and a default config.

A problem module defines a frozen config dataclass (every field typed, with a default that
solves the task, validated in ``__post_init__``) and a ``build(config) -> Problem``; it calls
:func:`register` at import. :mod:`stso_jax.problems` imports every module in the package, so a
new problem is one new file.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from stso_jax.problem import Problem


@dataclasses.dataclass(frozen=True)
class ProblemEntry:
    """A registered problem.

    Attributes:
        name: registry key, e.g. ``"heat1d"``.
        description: one line for ``stso list``.
        config_type: frozen dataclass of the physical and task parameters.
        build: ``config -> Problem``.
        train_defaults: overrides of the training config defaults (iterations, rollouts, lrs).
        plot: optional figures of the problem's own, drawn by ``stso plot`` after the generic
            ones: ``plot(problem, evaluation, figures_dir) -> list[pathlib.Path]`` with the
            built :class:`~stso_jax.problem.Problem`, the held-out
            :class:`~stso_jax.evaluation.Evaluation` (per-time state mean/std fields, sample
            trajectories and their controls, final actuator positions and widths) and the
            run's ``figures/`` directory; it returns the files it wrote. Draw on
            :func:`stso_jax.plotting.new_figure` (Agg canvas, no pyplot).
        metrics: optional task measures of the problem's own, added to ``summary.json`` by
            ``stso train`` and ``stso eval``: ``metrics(problem, evaluation) -> dict`` of
            JSON-serialisable values (e.g. the soft limb's final tip displacement).
    """

    name: str
    description: str
    config_type: type
    build: Callable[[Any], Problem]
    train_defaults: dict = dataclasses.field(default_factory=dict)
    plot: Callable[..., Any] | None = None
    metrics: Callable[..., dict] | None = None


_REGISTRY: dict[str, ProblemEntry] = {}


def register(
    name: str,
    description: str,
    config_type: type,
    build: Callable[[Any], Problem],
    train_defaults: dict | None = None,
    *,
    plot: Callable[..., Any] | None = None,
    metrics: Callable[..., dict] | None = None,
) -> ProblemEntry:
    """Add a problem to the registry (raises if ``name`` is taken by another definition).

    ``plot``, ``metrics``: the problem's own figures and summary measures (see
    :class:`ProblemEntry`), or None.
    """
    if not dataclasses.is_dataclass(config_type):
        raise ValueError(f"config_type of {name!r} must be a dataclass")
    entry = ProblemEntry(
        name,
        description,
        config_type,
        build,
        dict(train_defaults or {}),
        plot=plot,
        metrics=metrics,
    )
    existing = _REGISTRY.get(name)
    if existing is not None and existing.config_type is not config_type:
        raise ValueError(f"a problem named {name!r} is already registered")
    _REGISTRY[name] = entry
    return entry


def get(name: str) -> ProblemEntry:
    """The entry for ``name``; ``ValueError`` listing the known names otherwise."""
    if name not in _REGISTRY:
        raise ValueError(f"problem must be one of {', '.join(sorted(_REGISTRY))}; got {name!r}")
    return _REGISTRY[name]


def names() -> list[str]:
    """Registered problem names, sorted."""
    return sorted(_REGISTRY)


def build(name: str, config=None) -> Problem:
    """Build problem ``name`` from ``config`` (default: the registered default config)."""
    entry = get(name)
    return entry.build(config if config is not None else entry.config_type())
