"""What a run directory keeps so that a later session can tell its run is the one it trained.

A run's ``config.json`` holds a fingerprint: the shapes and steps of the problem it was built
with (:func:`fingerprint`), the configs it started with (:func:`trained_with`), the SHA-256 of
a problem file of one's own, and for a Problem object or a problem file the numbers of a short
probe (:mod:`~stso_jax.training.behaviour`). :func:`check_fingerprint` compares a session's
problem with it before anything is resumed, evaluated, plotted or loaded;
:func:`resumed_config` says which fields a resume may change (:data:`RESUMABLE_FIELDS`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import warnings

import jax

from stso_jax import config as configs
from stso_jax._files import finite_json
from stso_jax.problem import Problem
from stso_jax.problems import registry
from stso_jax.training import signals
from stso_jax.training.behaviour import PROBE_STEPS, behaviour, behaviour_change
from stso_jax.training.run_config import RunConfig
from stso_jax.training.run_dir import RunDirectory

# Fields a resumed run may change: more iterations continue the same run (the keys of
# iteration i do not depend on the total; at constant learning rates nothing else does), and
# the devices split the same rollouts (float32 rounding apart); anything else would make it a
# different run.
RESUMABLE_FIELDS = ("iterations", "devices")


def resumed_config(stored: RunConfig, overrides: dict, run_dir: RunDirectory) -> RunConfig:
    """The stored config of the run in ``run_dir`` with ``overrides``; ``ValueError`` if they
    change anything but the training's :data:`RESUMABLE_FIELDS`, lower ``iterations`` below
    what the run has done, or change it where the learning rates follow a schedule over the
    iterations (``lr_schedule``) and the run has trained."""
    updated = stored.with_overrides(overrides) if overrides else stored
    before, after = stored.to_dict(), updated.to_dict()
    of = {"problem_config": stored.problem_config, "train_config": stored.train}
    for section, config in of.items():
        resumable = RESUMABLE_FIELDS if section == "train_config" else ()
        nested = _nested_configs(config)
        for name, then, now in _differences(before[section] or {}, after[section] or {}, nested):
            if name not in resumable:
                raise ValueError(
                    f"{name} cannot change when resuming (the run has {then!r}, got {now!r}); "
                    f"only the training's {', '.join(RESUMABLE_FIELDS)} may change on a resume"
                )
    done = iterations_done(run_dir)
    schedule = stored.train.lr_schedule
    if updated.train.iterations != stored.train.iterations and schedule != "constant" and done:
        raise ValueError(
            f"iterations cannot change when resuming a run with lr_schedule={schedule!r}: its "
            f"learning rates follow a cosine over the {stored.train.iterations} iterations, so "
            "the run would match no config; start a new run (stso train --config "
            "DIR/config.json --set iterations=N --out NEW)"
        )
    if done is not None and updated.train.iterations < done:
        raise ValueError(
            f"iterations must be >= {done} to resume this run (it has done {done}), got "
            f"{updated.train.iterations}"
        )
    return updated


def iterations_done(run_dir: RunDirectory) -> int | None:
    """The step of the run's newest checkpoint directory; None if it has none."""
    steps = run_dir.checkpoint_steps()
    return steps[-1] if steps else None


def fingerprint(problem: Problem, source: str | None = None) -> dict:
    """What must not change between the sessions of one run: the problem's name, grid, state
    and noise shapes, actuators and how each actuator parameter is learned (its declared
    default rate and constraint), steps, ``dt``, ``rho``, its policy's class and parameter
    shapes; and the SHA-256 of the file of a problem of one's own (``source``:
    ``file.py:attr`` or ``module:attr``, :attr:`RunConfig.problem_source`), so that an edit
    of it is noticed."""
    params = jax.eval_shape(problem.init_design, jax.random.key(0))["policy"]
    grid = problem.grid
    stamp = {
        "name": problem.name,
        "grid": {
            "shape": list(grid.shape),
            "lengths": list(grid.lengths),
            "boundary": grid.boundary,
        },
        "state_shape": list(problem.spde.state_shape),
        "noise_shape": list(problem.spde.noise_shape),
        "n_actuators": problem.actuation.n_actuators,
        "actuator_parameters": {
            name: [spec.learning_rate, spec.constraint]
            for name, spec in problem.actuation.parameters().items()
        },
        "n_steps": problem.n_steps,
        "dt": problem.dt,
        "rho": problem.rho,
        "policy": type(problem.policy).__name__,
        "policy_shapes": [list(x.shape) for x in jax.tree.leaves(params)],
        **_source_digest(source),
    }
    # as config.json gives it back (a per-axis boundary is a tuple here, a list there; a
    # NumPy integer a Python one)
    return finite_json(stamp)


def _source_digest(source: str | None) -> dict:
    """``{"source_file": path, "source_sha256": hex}`` of a problem's file; {} for the
    library's problems and where the file cannot be found or read."""
    path = None if source is None else registry.source_file(source)
    digest = registry.file_digest(path)
    return {} if digest is None else {"source_file": str(path), "source_sha256": digest}


_PAST = {
    "resume": "resumed",
    "evaluate": "evaluated",
    "plot": "plotted",
    "load": "loaded",
    "compare": "compared",
}


def check_fingerprint(
    run_config: RunConfig, now: dict, what: str, problem: Problem, *, trained: bool = True
) -> dict:
    """The fingerprint a session of ``what`` (resume, evaluate, plot, load, compare) keeps.

    Refuses a run whose problem is now built with other shapes or steps (entries only one of
    the two fingerprints has, another library version's, are left out), or whose
    ``config.json`` configs were edited (:func:`trained_with`; a resume of a run that has not
    ``trained`` yet, stopped before its first checkpoint, starts again and may take other
    ``iterations`` under a learning-rate schedule too). A problem file edited
    since the run last checked it is probed again (:mod:`~stso_jax.training.behaviour`) when this
    process built the problem from the file as it is now: a problem that behaves otherwise is
    refused (only warned about when loaded: nothing is written), one that behaves the same is
    taken, with a warning, and the file's new digest (the earlier ones in
    ``source_sha256_earlier``). A warning instead where that cannot be told: code
    imported before the edit (a notebook's module), probes of two library versions or with
    numbers that are not finite, a run stored before probes were recorded. A run of a Problem
    object is probed against the object given now (:func:`_check_object`).
    """
    stored = run_config.fingerprint
    if stored is None:
        return now
    # what is compared below, not as shapes: the file's digests, probe and configs
    checked_apart = (
        "source_file",
        "source_sha256",
        "source_sha256_earlier",
        "behaviour",
        "trained_with",
    )
    both = (set(stored) & set(now)) - {*checked_apart, "actuator_parameters"}
    if not all(_agree(stored[k], now[k]) for k in both):
        raise ValueError(_mismatch({k: stored[k] for k in both}, {k: now[k] for k in both}, what))
    _check_actuator_parameters(stored.get("actuator_parameters"), now, what)
    _check_seal(stored.get("trained_with"), what)  # before an untrained resume reseals it
    if not trained and isinstance(stored.get("trained_with"), dict):
        stored = _with_iterations(stored, run_config.train.iterations)
    _check_trained_with(run_config, stored.get("trained_with"), what)
    if run_config.problem is None and "behaviour" in stored:
        return _check_object(stored, problem, what)
    if "source_sha256" not in stored or stored["source_sha256"] == now.get("source_sha256"):
        return stored
    return _check_edited_file(run_config, stored, now, what, problem)


def _check_actuator_parameters(then: dict | None, now: dict, what: str) -> None:
    """Refuse a design of other actuator parameters (whatever the library version: another
    set is another design), and a resume under other declared learning rates or constraints
    (they do not change how a trained design scores, so evaluating it goes on)."""
    if not isinstance(then, dict) or "actuator_parameters" not in now:
        return  # a run stored before they were recorded
    current = now["actuator_parameters"]
    if set(then) != set(current) or (what == "resume" and then != current):
        raise ValueError(
            _mismatch({"actuator_parameters": then}, {"actuator_parameters": current}, what)
        )


def _agree(then, now) -> bool:
    """Equal; two dicts on the keys both have, at every depth (another version's entries, a
    ``grid`` entry a later one adds, are left out)."""
    if isinstance(then, dict) and isinstance(now, dict):
        return all(_agree(then[k], now[k]) for k in then.keys() & now.keys())
    return then == now


def _check_edited_file(
    run_config: RunConfig, stored: dict, now: dict, what: str, problem: Problem
) -> dict:
    """:func:`check_fingerprint` of a run whose problem file's digest is not the one stored:
    the probe decides where it can, a warning says why where it cannot."""
    file = stored["source_file"]
    if "source_sha256" not in now:
        changed = f"the problem file {file} cannot be read now"
    else:
        changed = (
            f"the problem file {file} changed since the run last checked it (SHA-256 "
            f"{stored['source_sha256'][:12]}... then, {now['source_sha256'][:12]}... now)"
        )
        if "behaviour" not in stored:
            pass  # a run of an earlier version: nothing to compare with
        elif registry.loaded_digest(run_config.problem_source) != now["source_sha256"]:
            changed += ", and this process built its problem from code imported before the edit"
        else:
            moved, sure = behaviour_change(stored["behaviour"], probe(problem))
            if not moved and sure:
                kept = "the run goes on with it and config.json keeps both digests"
                if what != "resume":
                    kept = f"the run is {_PAST[what]} with it"
                warnings.warn(
                    f"{changed}; the problem it builds now behaves as before in the probe "
                    f"({PROBE_STEPS} steps from the initial state, one step at later times), so "
                    f"{kept}. An edit that acts only where the probe does not look is not seen: "
                    "if yours changes the problem, train it as a new run",
                    stacklevel=5,
                )
                earlier = [*stored.get("source_sha256_earlier", []), stored["source_sha256"]]
                return {
                    **stored,
                    "source_sha256": now["source_sha256"],
                    "source_sha256_earlier": earlier,
                }
            if moved and sure:
                # what to do before the list of what moved, which can be long
                message = f"{changed}, and the problem it builds now behaves differently"
                if what != "load":
                    raise ValueError(
                        f"cannot {what} this run: {message}; restore the file, or train the "
                        f"new problem as a new run. What moved in the probe: {moved}"
                    )
                warnings.warn(
                    f"{message}; the run is loaded with the problem built now. What moved in "
                    f"the probe: {moved}",
                    stacklevel=5,
                )
                return stored
            if moved:
                changed += f" (its probe moved, {moved}; across library versions or overflowing)"
    warnings.warn(
        f"{changed}; the run is {_PAST[what]} with the problem the file builds now, which may not "
        "be the one it was trained on",
        stacklevel=5,
    )
    return stored


def trained_with(run_config: RunConfig) -> dict:
    """The config fields a run starts with that no session may change (all but
    :data:`RESUMABLE_FIELDS`, and ``iterations`` too under a learning-rate schedule), kept in
    the fingerprint: a hand edit of ``config.json``'s configs is then noticed."""
    data = run_config.to_dict()
    problem = data["problem_config"] or {}
    # under a schedule over the iterations their number is part of every learning rate
    kept = RESUMABLE_FIELDS if run_config.train.lr_schedule == "constant" else ("devices",)
    train = {k: v for k, v in data["train_config"].items() if k not in kept}
    return _sealed(finite_json({"problem_config": problem, "train_config": train}))


def _sealed(record: dict) -> dict:
    """``record`` with ``"sha256"``, the digest of the rest: an edit of a field that changes
    both of ``config.json``'s copies of it (a search and replace) no longer matches it. The
    digest is of the values, not of how a JSON writer spells them: a number equal to a float
    counts as that float (``1`` and ``1.0`` are one value, as the field-by-field check has it)."""
    rest = {k: v for k, v in record.items() if k != "sha256"}
    text = json.dumps(_canonical(rest), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return {**rest, "sha256": hashlib.sha256(text.encode()).hexdigest()}


def _canonical(value):
    """``value`` (parsed JSON) with every number that a float equals as that float."""
    if isinstance(value, dict):
        return {k: _canonical(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_canonical(v) for v in value]
    if isinstance(value, int | float) and not isinstance(value, bool) and float(value) == value:
        return float(value)
    return value


def _check_seal(then: dict | None, what: str) -> None:
    """Refuse (warn when loading) a ``trained_with`` record that no longer matches its own
    digest (:func:`_sealed`); a record without one (an earlier version's) passes."""
    if not isinstance(then, dict) or "sha256" not in then:
        return
    if _sealed(then)["sha256"] == then["sha256"]:
        return
    _edited(
        "config.json was edited since the run started: its record of the configs the run was "
        "trained with (fingerprint.trained_with) no longer matches its SHA-256, so neither "
        "copy says what the run was trained with",
        what,
        "restore config.json",
    )


def _with_iterations(stored: dict, iterations: int) -> dict:
    """``stored`` whose ``trained_with`` holds ``iterations``, if it holds any (it does under
    a learning-rate schedule)."""
    then = stored["trained_with"]
    train = then.get("train_config")
    if not isinstance(train, dict) or "iterations" not in train:
        return stored
    train = {**train, "iterations": iterations}
    record = {**then, "train_config": train}
    return {**stored, "trained_with": _sealed(record) if "sha256" in then else record}


def _check_trained_with(run_config: RunConfig, then: dict | None, what: str) -> None:
    """Refuse (warn when loading) a run whose ``config.json`` configs now differ from those
    it started with; fields only one of them has (another library version's) are left out."""
    if not isinstance(then, dict):
        return  # a run stored before this was recorded
    now = trained_with(run_config)
    of = {"problem_config": run_config.problem_config, "train_config": run_config.train}
    changed = [
        f"{name}: {a!r} then, {b!r} now"
        for section, config in of.items()
        for name, a, b in _differences(
            then.get(section) or {}, now[section], _nested_configs(config)
        )
    ]
    if not changed:
        return
    _edited(
        f"config.json was edited since the run started ({'; '.join(changed[:3])}), so it no "
        "longer says what the run was trained with",
        what,
        "restore those values",
    )


def _edited(message: str, what: str, restore: str) -> None:
    """A hand edit of ``config.json``: refused for ``what``, warned of when loading."""
    if what == "load":
        warnings.warn(f"{message}; the run is loaded with the edited config", stacklevel=6)
        return
    raise ValueError(
        f"cannot {what} this run: {message}; {restore}, or train the edited config as a new "
        "run (stso train --config DIR/config.json --out NEW)"
    )


def _differences(then: dict, now: dict, nested: set[str], prefix: str = ""):
    """``(dotted name, then, now)`` of the fields both dicts have that differ: the nested
    configs ``nested`` (dotted names, :func:`_nested_configs`) field by field, any other field
    (a dict-valued one, ``learning_rates``, too) whole. One side's own fields (another
    version's) are left out."""
    for name, value in now.items():
        if name not in then:
            continue
        path = f"{prefix}{name}"
        if path in nested and isinstance(value, dict) and isinstance(then[name], dict):
            yield from _differences(then[name], value, nested, f"{path}.")
        elif then[name] != value:
            yield path, then[name], value


def _nested_configs(config) -> set[str]:
    """:func:`~stso_jax.config.nested_paths` of a config instance; none for None."""
    return configs.nested_paths(type(config)) if dataclasses.is_dataclass(config) else set()


def _check_object(stored: dict, problem: Problem, what: str) -> dict:
    """The fingerprint of a run trained on a Problem object, given ``problem`` now: refused
    (warned about when loaded) if the probe says it behaves otherwise, e.g. a notebook cell
    re-run with another coefficient before a resume."""
    moved, sure = behaviour_change(stored["behaviour"], probe(problem))
    if not moved:
        return stored
    message = f"the Problem given now behaves otherwise than the one trained on ({moved})"
    if not sure:
        warnings.warn(
            f"{message}, across library versions or overflowing; the run is {_PAST[what]} with "
            "the Problem given now, which may not be the one it was trained on",
            stacklevel=5,
        )
    elif what == "load":
        warnings.warn(f"{message}; the run is loaded with the Problem given now", stacklevel=5)
    else:
        raise ValueError(
            f"cannot {what} this run: {message}; pass the Problem it was trained on, or train "
            "this one as a new run"
        )
    return stored


def probe(problem: Problem) -> dict:
    """:func:`behaviour` of ``problem``, its compile shielded as the update's is: a first signal
    waits for it, then stops the command."""
    with signals.soft():
        numbers = behaviour(problem)
    if signals.stop_requested():
        raise KeyboardInterrupt
    return numbers


def _mismatch(stored: dict, now: dict, what: str) -> str:
    changed = sorted(k for k in set(stored) | set(now) if stored.get(k) != now.get(k))
    details = "; ".join(f"{k}: {stored.get(k)!r} then, {now.get(k)!r} now" for k in changed[:3])
    return (
        f"cannot {what} this run: the problem built now differs from the one it was trained "
        f"with ({details})"
    )
