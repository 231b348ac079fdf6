"""What defines a run: the problem (by reference), its config and the training config.

A run directory's ``config.json`` is :meth:`RunConfig.to_dict`; ``stso train --config FILE``
rebuilds the run from it. It records the library version that wrote it: loading a run written
by another version warns, and says so when the file no longer loads; a file without a field
the config now has warns naming the field and the default it takes. This module imports no
JAX.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any

from stso_jax import __version__
from stso_jax import config as configs
from stso_jax._files import write_json
from stso_jax.config import TrainConfig
from stso_jax.problems import registry

TRAIN_PREFIX, PROBLEM_PREFIX = "train.", "problem."


class RunVersionWarning(UserWarning):
    """A run directory was written by another version of stso_jax."""


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything that defines a run.

    Attributes:
        problem: the problem's name or reference (``heat1d``, ``my_ac.py:build``,
            :mod:`stso_jax.problems.registry`); None for a :class:`~stso_jax.problem.Problem`
            object passed to :func:`stso_jax.train`, which only Python can pass again.
        problem_config: the problem's config dataclass instance (None without ``problem``).
        train: the training config.
        problem_source: where a fresh process imports the problem from (a factory's module
            or absolute file, :attr:`ProblemEntry.source`); None for the library's problems.
        fingerprint: what the built problem looked like when the run started (name, shapes,
            steps, ``dt``, ``rho``, the SHA-256 of a problem file of one's own;
            :func:`stso_jax.training.fingerprint.fingerprint`), checked when the run is resumed or
            evaluated.
    """

    problem: str | None
    problem_config: Any
    train: TrainConfig
    problem_source: str | None = None
    fingerprint: dict | None = None

    @classmethod
    def default(cls, problem) -> RunConfig:
        """The problem's default config and its training defaults (``problem``: a name, a
        reference or a factory, :func:`~stso_jax.problems.registry.resolve`)."""
        entry = registry.resolve(problem)
        train = configs.with_overrides(TrainConfig(), dict(entry.train_defaults))
        return cls(entry.name, entry.default_config(), train, entry.source)

    @property
    def entry(self) -> registry.ProblemEntry:
        """The problem's registry entry; ``ValueError`` for a run of a Problem object."""
        if self.problem is None:
            raise ValueError(
                "this run was trained from a Problem object in Python, which only Python can "
                "rebuild: pass the same object again (stso_jax.train(problem, out=..., "
                "resume=True), evaluate_run(dir, problem=...), plot_run(dir, problem=...), "
                "compare_runs(dirs, rollouts=R, problems=[...])), or "
                "train from a factory reference instead (stso train my_file.py:build)"
            )
        return registry.resolve(self.problem, source=self.problem_source)

    def with_overrides(self, overrides: dict[str, Any]) -> RunConfig:
        """Set fields by name: a field of the problem config or of the training config
        (dotted for nested ones, ``optimizer.b2``; a unique last part is enough,
        ``policy_lr``); ``train.NAME`` or ``problem.NAME`` where a name is in both.

        Raises ``ValueError`` naming the field for an unknown name, a value of the wrong kind
        or one out of range.
        """
        problem_values, train_values, given = {}, {}, {}
        for name, value in overrides.items():
            target = self._owner(name)
            if target == "train":
                bare, config_type = name.removeprefix(TRAIN_PREFIX), TrainConfig
            else:
                bare, config_type = name.removeprefix(PROBLEM_PREFIX), type(self.problem_config)
            field = (target, configs.resolve_path(config_type, bare))
            if field in given:  # one spelling would win over the other, silently
                raise ValueError(f"{field[1]} is given twice (as {given[field]} and {name})")
            given[field] = name
            (train_values if target == "train" else problem_values)[bare] = value
        problem_config = self.problem_config
        if problem_values:
            problem_config = configs.with_overrides(problem_config, problem_values)
        return dataclasses.replace(
            self,
            problem_config=problem_config,
            train=configs.with_overrides(self.train, train_values),
        )

    def _owner(self, name: str) -> str:
        in_train = configs.resolve_path(TrainConfig, name.removeprefix(TRAIN_PREFIX)) is not None
        in_problem = self.problem_config is not None and (
            configs.resolve_path(type(self.problem_config), name.removeprefix(PROBLEM_PREFIX))
            is not None
        )
        if name.startswith(TRAIN_PREFIX) and in_train:
            return "train"
        if name.startswith(PROBLEM_PREFIX) and in_problem:
            return "problem"
        if in_train and in_problem:
            raise ValueError(
                f"{name} is a field of both the problem and the training config: write "
                f"problem.{name} or train.{name} (as a keyword of stso_jax.train, "
                f"**{{'train.{name}': ...}})"
            )
        if in_train:
            return "train"
        if in_problem:
            return "problem"
        problem_fields = (
            configs.field_paths(type(self.problem_config)) if self.problem_config else []
        )
        train_fields = configs.field_paths(TrainConfig)
        hint = configs.did_you_mean(name, [*problem_fields, *train_fields])
        raise ValueError(
            f"unknown field {name!r}{hint}; problem fields: "
            f"{', '.join(problem_fields) or 'none'}; training fields: {', '.join(train_fields)}"
        )

    # -- JSON -------------------------------------------------------------------------------

    def to_dict(self) -> dict:
        return {
            "stso_jax_version": __version__,
            "problem": self.problem,
            "problem_source": self.problem_source,
            "problem_config": None
            if self.problem_config is None
            else configs.to_dict(self.problem_config),
            "train_config": configs.to_dict(self.train),
            "fingerprint": self.fingerprint,
        }

    @classmethod
    def from_dict(cls, data: dict, *, origin: str = "run config") -> RunConfig:
        """Rebuild from :meth:`to_dict` output; ``ValueError`` naming ``origin`` if it is not
        a run config (and the version that wrote it, if another)."""
        if not isinstance(data, dict):
            raise ValueError(f"{origin} must be a JSON object, got {type(data).__name__}")
        written_by = data.get("stso_jax_version")
        other_version = written_by != __version__
        if other_version:
            warnings.warn(
                f"{origin} was written by stso_jax {written_by or 'before 0.2'}; this is "
                f"{__version__}",
                RunVersionWarning,
                stacklevel=3,
            )
        try:
            config, missing = cls._parse(data)
        except ValueError as error:
            if other_version:
                raise ValueError(
                    f"{origin} (written by stso_jax {written_by or 'before 0.2'}, this is "
                    f"{__version__}) does not load: {error}"
                ) from None
            raise ValueError(f"{origin}: {error}") from None
        if missing:
            listed = ", ".join(f"{name} = {value!r}" for name, value in missing.items())
            warnings.warn(
                f"{origin} has no value for {listed}: written before these fields existed (in "
                "the library, or in the problem file's config), it takes today's defaults, "
                "which may not be what the run was trained with",
                RunVersionWarning,
                stacklevel=3,
            )
        return config

    @classmethod
    def _parse(cls, data: dict) -> tuple[RunConfig, dict[str, Any]]:
        """The run config and the fields ``data`` leaves out (:func:`configs.missing_fields`,
        prefixed ``train_config.`` / ``problem_config.``)."""
        missing = [k for k in ("problem", "problem_config", "train_config") if k not in data]
        if missing:
            raise ValueError(f"it lacks {', '.join(missing)}")
        problem, source = data["problem"], data.get("problem_source")
        if problem is not None and not isinstance(problem, str):
            raise ValueError(f"problem must be a name or a reference string, got {problem!r}")
        if source is not None and not isinstance(source, str):
            raise ValueError(f"problem_source must be a string, got {source!r}")
        fingerprint = data.get("fingerprint")
        if fingerprint is not None and not isinstance(fingerprint, dict):
            raise ValueError(f"fingerprint must be an object, got {fingerprint!r}")
        train = configs.from_dict(TrainConfig, data["train_config"])
        missing = configs.missing_fields(TrainConfig, data["train_config"], "train_config.")
        if problem is None:
            return cls(None, None, train, None, fingerprint), missing
        entry = registry.resolve(problem, source=source)
        stored = data["problem_config"]
        known = {f.name for f in dataclasses.fields(entry.config_type)}
        gone = sorted(set(stored) - known) if isinstance(stored, dict) else []
        if gone and entry.source is not None:  # a problem of one's own (file or module)
            values = ", ".join(f"{name}={stored[name]!r}" for name in gone)
            edited = "its problem file was edited since"
            if not registry.is_file_reference(source or entry.source):
                edited = "its module changed since (edited, or another version installed)"
            raise ValueError(
                f"the run was trained with {values}, which {entry.config_type.__name__} no "
                f"longer has: {edited}; put the field(s) back (with those values), or train "
                "the edited problem as a new run"
            )
        problem_config = configs.from_dict(entry.config_type, stored)
        missing.update(
            configs.missing_fields(entry.config_type, data["problem_config"], "problem_config.")
        )
        return cls(problem, problem_config, train, source or entry.source, fingerprint), missing

    def save(self, path) -> None:
        """Write ``config.json`` atomically."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path) -> RunConfig:
        """Read a file written by :meth:`save` (``ValueError`` if it is not a run config)."""
        data = configs.load_json_object(path, "config")
        return cls.from_dict(data, origin=str(path))
