"""Checkpoints of a run with orbax-checkpoint: the latest few and the best.

A checkpoint at step ``k`` (``k`` iterations done) holds two items:

* ``state`` — the :class:`~stso_jax.training.core.TrainState` (every field of it: design,
  optimizer state, iteration, and what the guard against non-finite updates keeps), saved
  with ``StandardSave`` and restored into the structure of a fresh state;
* ``history`` — the metrics history (column name -> list, one entry per iteration
  ``0..k-1``; a missing or non-finite value is ``null``) as JSON, so a resumed run continues
  its ``metrics.csv`` exactly.

Retention: the ``keep`` most recent steps and the one with the lowest ``score`` (a float the
caller passes with each save, not finite for a checkpoint that must never count as the best). Saves
are synchronous and run in a :func:`~stso_jax.training.signals.critical` section, so a
checkpoint is complete when ``save`` returns, whatever signal arrives meanwhile. Restoring the
latest checkpoint falls back to the newest intact one, with a warning, when it is damaged;
an intact checkpoint of another state (other entries or shapes, read from its metadata before
any array) is refused with a message naming them.

The writer of a run (the process holding its lock) sets a damaged checkpoint aside as
``STEP.damaged``; a reader (``read_only``: :func:`~stso_jax.load_run` of a run another process
may be training) changes nothing: it skips a checkpoint that cannot be read, or that the
writer deleted meanwhile, and takes the next older one.
"""

from __future__ import annotations

import json
import logging
import math
import pathlib
import shutil
import sys
import time
import warnings

import jax
import orbax.checkpoint as ocp

from stso_jax import _checks
from stso_jax._files import RunIOError, finite_json
from stso_jax.training import signals
from stso_jax.training.run_dir import step_directories

_SCORE = "score"
#: the score of a checkpoint that must never count as the best: the largest float, not +inf,
#: which JSON (orbax's metrics file) cannot hold
NEVER_BEST = sys.float_info.max
_READER_ATTEMPTS = 5  # a reader lists the checkpoints again after a writer's rotation


class CheckpointWarning(UserWarning):
    """A damaged checkpoint was skipped."""


class Checkpoints:
    """The checkpoints under ``directory`` (created on first save).

    Args:
        directory: e.g. ``DIR/checkpoints``.
        keep: how many of the most recent checkpoints to keep (>= 1), besides the best.
        read_only: restore only; nothing under ``directory`` is renamed, deleted or created
            (for a process that does not hold the run's lock).
    """

    def __init__(self, directory, *, keep: int = 3, read_only: bool = False):
        self.directory = pathlib.Path(directory).absolute()
        self.keep = _checks.positive_int("keep", keep)
        self.read_only = read_only
        # orbax logs every save and restore at INFO (and read_only options at WARNING); a
        # training loop needs none of that (and at ERROR about the damaged files this class
        # reports itself).
        logging.getLogger("absl").setLevel(logging.CRITICAL)
        _quiet_orphaned_reads()  # this class reports an unreadable checkpoint itself
        policies = ocp.checkpoint_managers
        options = ocp.CheckpointManagerOptions(
            best_fn=lambda metrics: metrics[_SCORE],
            best_mode="min",
            read_only=read_only,
            create=not read_only,
            enable_async_checkpointing=False,
            preservation_policy=policies.AnyPreservationPolicy(
                [
                    policies.LatestN(n=keep),
                    policies.BestN(
                        get_metric_fn=lambda metrics: metrics[_SCORE], reverse=True, n=1
                    ),
                ]
            ),
        )
        if not read_only:
            self._remove_unfinished_saves()
        attempt = 0
        while True:  # a writer sets one damaged checkpoint aside or more per turn
            attempt += 1
            _reading()  # orbax reads every checkpoint's metadata here
            try:
                self._manager = ocp.CheckpointManager(
                    self.directory,
                    options=options,
                    item_handlers={
                        "state": ocp.StandardCheckpointHandler(),
                        "history": ocp.JsonCheckpointHandler(),
                    },
                )
                break
            except Exception as error:  # orbax reads every checkpoint's metadata here
                damaged = _unreadable_steps(self.directory)
                if read_only:
                    if damaged:
                        raise ValueError(
                            f"checkpoint {damaged[0]} in {self.directory} is damaged; a "
                            "command that writes the run (stso eval DIR, stso train --resume "
                            "DIR) sets it aside"
                        ) from None
                    if attempt < _READER_ATTEMPTS:
                        time.sleep(0.2)  # the writer was rotating checkpoints: list again
                        continue
                if not damaged:
                    raise
                for step in damaged:
                    self._set_aside(step, error)

    def save(self, step: int, state, history: dict, score: float) -> bool:
        """Save ``state`` and ``history`` as step ``step`` with quality ``score`` (lower is
        better; non-finite: never the best). Returns False, saving nothing, if step ``step``
        exists already. A failing file system raises :class:`RunIOError`."""
        self._writable()
        if step in self.all_steps():
            return False
        score = float(score)
        if not math.isfinite(score):
            score = NEVER_BEST
        with signals.critical():
            try:
                self._manager.save(
                    step,
                    args=ocp.args.Composite(
                        state=ocp.args.StandardSave(state),
                        history=ocp.args.JsonSave(finite_json(history)),
                    ),
                    metrics={_SCORE: score},
                    force=True,
                )
            except Exception as error:
                cause = _os_error(error)
                if cause is None:
                    raise
                raise RunIOError(
                    cause.errno,
                    f"cannot write checkpoint {step} in {self.directory}: "
                    f"{cause.strerror or cause}",
                ) from None
        return True

    def restore(self, target, step: int | str | None = None):
        """``(state, history)`` of ``step`` into the structure, dtypes and shardings of
        ``target`` (a fresh state). ``step``: a step, ``"best"``, or None for the latest
        checkpoint (the newest one that loads when later ones are damaged, a
        :class:`CheckpointWarning` each)."""
        steps = self.all_steps()
        if not steps:
            raise ValueError(f"no checkpoint found in {self.directory}")
        if step == "best":
            return self._restore_best(target)
        if step is not None:
            if step not in steps:
                raise ValueError(f"checkpoint must be one of {steps}, got {step}")
            return self._restore_one(target, step)
        for _ in range(_READER_ATTEMPTS):
            rotated = False  # a candidate was deleted meanwhile by the run's writer
            for candidate in reversed(steps):
                try:
                    return self._restore_one(target, candidate)
                except _Rotated:
                    rotated = True
                except _Damaged as damaged:  # the next older one
                    if self.read_only:
                        self._skip(candidate, damaged.cause)
                    else:
                        self._set_aside(candidate, damaged.cause)
                        self._manager.reload()
            if not rotated:
                break
            self._manager.reload()  # list the writer's newer checkpoints
            steps = self.all_steps()
        raise ValueError(f"no checkpoint in {self.directory} can be read")

    def _restore_best(self, target):
        """The checkpoint of the lowest score; a reader follows the writer's new best when
        the one it listed is deleted meanwhile (each new best replaces the old)."""
        for _ in range(_READER_ATTEMPTS):
            step = self.best_step()
            if step is None:
                return self.restore(target)  # the latest, as orbax would have none as best
            try:
                return self._restore_one(target, step)
            except _Rotated:
                continue
        raise ValueError(f"the best checkpoint in {self.directory} kept changing while read")

    def _restore_one(self, target, step: int):
        """Checkpoint ``step``, or a ``ValueError`` that says why not: another state
        (:class:`_Mismatch`, naming the entries), deleted while it was read (:class:`_Rotated`,
        the steps listed again) or damaged (:class:`_Damaged`, orbax's reason)."""
        try:
            return self._restore(target, step)
        except _Mismatch:
            raise
        except Exception as error:
            if not (self.directory / str(step)).is_dir():  # metadata may be half deleted too
                self._manager.reload()
                raise _Rotated(
                    f"checkpoint {step} in {self.directory} was deleted while it was read "
                    f"(a run training meanwhile keeps its latest {self.keep} and its best); "
                    f"its checkpoints are now {self.all_steps()}"
                ) from None
            if self._readable(step):  # intact files, another structure
                raise self._mismatch(step, str(error)) from None
            raise _Damaged(step, self.directory, error) from None

    def _readable(self, step: int) -> bool:
        """Whether checkpoint ``step`` restores as saved, without a target structure."""
        # a process may have other devices than the one that saved: fall back to one
        fallback = jax.sharding.SingleDeviceSharding(jax.devices()[0])
        _reading()
        try:
            self._manager.restore(
                step,
                args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(fallback_sharding=fallback),
                    history=ocp.args.JsonRestore(),
                ),
            )
        except Exception:
            return False
        return True

    def _skip(self, step: int, error: BaseException) -> None:
        """A reader's warning about checkpoint ``step``, which it leaves as it is."""
        self._warn(step, error, "cannot be read", "left as it is")

    def _writable(self) -> None:
        if self.read_only:
            raise RuntimeError(f"{self.directory} was opened read-only")

    def _remove_unfinished_saves(self) -> None:
        """Delete ``STEP.orbax-checkpoint-tmp*``: a save killed mid-write (SIGKILL, a full
        disk) leaves one, never a checkpoint (orbax renames it to ``STEP`` once it is whole).
        Only a writer, which holds the run's lock, calls this."""
        if not self.directory.is_dir():
            return
        for path in self.directory.iterdir():
            step, suffix, rest = path.name.partition(ocp.utils.TMP_DIR_SUFFIX)
            unfinished = suffix and step.isdigit() and not rest.strip("-0123456789")
            if unfinished and path.is_dir():
                try:
                    shutil.rmtree(path)
                except OSError as error:  # harmless where it stays: never read as a step
                    warnings.warn(f"could not delete {path} ({error})", stacklevel=3)

    def _set_aside(self, step: int, error: BaseException) -> None:
        """Rename the damaged checkpoint ``step`` to ``STEP.damaged`` (kept for inspection,
        no longer a checkpoint, so a resumed run can save that step again), with a warning."""
        source = self.directory / str(step)
        target = self.directory / f"{step}.damaged"
        n = 1
        while target.exists():
            n += 1
            target = self.directory / f"{step}.damaged{n}"
        source.rename(target)
        self._warn(step, error, "is damaged", f"set aside as {target.name}")

    def _warn(self, step: int, error: BaseException, state: str, done: str) -> None:
        """``checkpoint STEP in DIR <state> (<error>); <done>, using checkpoint K``."""
        older = [s for s in step_directories(self.directory) if s < step]
        what = f"using checkpoint {older[-1]}" if older else "no older checkpoint"
        reason = _brief(error)
        global abandoned_reads
        abandoned_reads = True
        warnings.warn(
            f"checkpoint {step} in {self.directory} {state} ({type(error).__name__}: "
            f"{reason}); {done}, {what}",
            CheckpointWarning,
            stacklevel=4,
        )

    def _check_layout(self, abstract, step: int) -> None:
        """Raise :class:`_Mismatch`, naming the entries, where checkpoint ``step`` holds
        another tree or other shapes than ``abstract``. Read from the stored metadata, before
        any array: a restore that fails on one array leaves orbax's reads of the others
        running, their errors never retrieved."""
        stored = _layout(self._manager.item_metadata(step)["state"].tree)
        wanted = _layout(abstract)
        problems = []
        if missing := sorted(wanted.keys() - stored.keys()):
            problems.append(f"it lacks {_some(missing)}")
        if extra := sorted(stored.keys() - wanted.keys()):
            problems.append(f"it has {_some(extra)}, which this run does not")
        problems += [
            f"{path} is {stored[path]} there, {shape} here"
            for path, shape in wanted.items()
            if path in stored and None not in (shape, stored[path]) and stored[path] != shape
        ]
        if problems:
            raise self._mismatch(step, "; ".join(problems[:3]))

    def _mismatch(self, step: int, detail: str) -> _Mismatch:
        return _Mismatch(
            f"checkpoint {step} in {self.directory} does not match this run's state "
            f"(written by another version or problem?): {detail}"
        )

    def _restore(self, target, step: int):
        _reading()
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, target)
        self._check_layout(abstract, step)
        restored = self._manager.restore(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardRestore(abstract), history=ocp.args.JsonRestore()
            ),
        )
        history = {
            k: [math.nan if v is None else v for v in values]
            for k, values in restored["history"].items()
        }
        return restored["state"], history

    def delete(self, step: int) -> None:
        """Remove checkpoint ``step`` (one that holds a design known to be bad)."""
        self._writable()
        with signals.critical():
            self._manager.delete(step)

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def best_step(self) -> int | None:
        return self._manager.best_step()

    def all_steps(self) -> list[int]:
        return sorted(self._manager.all_steps())

    def close(self) -> None:
        self._manager.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _Mismatch(ValueError):
    """A readable checkpoint of another state than the run's."""


class _Rotated(ValueError):
    """A checkpoint a reader listed was deleted by the run's writer while it read it."""


class _Damaged(ValueError):
    """A checkpoint whose files cannot be read; ``cause`` is orbax's error."""

    def __init__(self, step: int, directory: pathlib.Path, cause: BaseException):
        reason = " ".join(str(cause).split())[:160]
        super().__init__(
            f"checkpoint {step} in {directory} cannot be read ({type(cause).__name__}: {reason})"
        )
        self.cause = cause


def _quiet_orphaned_reads() -> None:
    """Keep the orphans of a failed orbax restore off the user's terminal.

    When one array of a checkpoint cannot be read, orbax's restore raises and closes its event
    loop while tensorstore still completes the other reads: each completion then calls the
    closed loop (``RuntimeError: Event loop is closed``, printed through
    ``sys.unraisablehook``) and each failed read is logged by asyncio (``Task exception was
    never retrieved``, or of a Future), dozens of tracebacks around the one warning that
    matters. Both are dropped, and only they, the first only within a minute of a read: every
    other unraisable exception and asyncio record goes where it went before. Installed by each
    :class:`Checkpoints` (once: again only if something has replaced the hook since).
    """
    hook = sys.unraisablehook
    if not getattr(hook, "_stso_orphans", False):

        def quiet(unraisable, previous=hook):
            if not (_closed_loop_callback(unraisable) and _reading_recently()):
                previous(unraisable)

        quiet._stso_orphans = True
        sys.unraisablehook = quiet
    logger = logging.getLogger("asyncio")
    if not any(isinstance(f, _OrphanedReads) for f in logger.filters):
        logger.addFilter(_OrphanedReads())


#: whether a restore has given up on a damaged checkpoint in this process: its other reads
#: end in reference cycles, which a command collects under its quiet hook (stso_jax.cli)
abandoned_reads = False

_ORPHAN_SECONDS = 60.0  # how long after a read began its orphans may still complete
_last_read = -math.inf  # time.monotonic() when a Checkpoints last began to read


def _reading() -> None:
    """Note that orbax is about to read checkpoints (their orphans are quieted from now)."""
    global _last_read
    _last_read = time.monotonic()


def _reading_recently() -> bool:
    return time.monotonic() - _last_read < _ORPHAN_SECONDS


def _closed_loop_callback(unraisable) -> bool:
    """A native thread's callback into an event loop already closed (an orphaned read)."""
    error, trace = unraisable.exc_value, unraisable.exc_traceback
    return (
        isinstance(error, RuntimeError)
        and str(error) == "Event loop is closed"
        and trace is not None
        and trace.tb_frame.f_code.co_name == "call_soon_threadsafe"
    )


class _OrphanedReads(logging.Filter):
    """Drops asyncio's "never retrieved" records of failed tensorstore reads."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if "exception was never retrieved" not in message.partition("\n")[0]:
            return True
        error = record.exc_info[1] if record.exc_info else None
        text = f"{message} {error}"
        return "tensorstore" not in text and "orbax" not in text


def _layout(tree) -> dict[str, tuple[int, ...] | None]:
    """``{path: shape}`` of the leaves of a state or of its stored metadata (whose
    dataclasses and tuples are dicts and lists), the paths written alike for both; None for
    a leaf without a shape."""
    layout = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        names = [str(getattr(k, "key", getattr(k, "name", getattr(k, "idx", k)))) for k in path]
        shape = getattr(leaf, "shape", None)
        layout["/".join(names)] = None if shape is None else tuple(shape)
    return layout


def _some(paths: list[str]) -> str:
    return ", ".join(paths[:3]) + (f" and {len(paths) - 3} more" if len(paths) > 3 else "")


def _unreadable_steps(directory: pathlib.Path) -> list[int]:
    """Steps whose metadata or metrics files are not JSON (what orbax reads on start)."""
    damaged = []
    for step in step_directories(directory):
        for name in ("_CHECKPOINT_METADATA", "metrics/metrics"):
            path = directory / str(step) / name
            if not path.exists():
                continue
            try:
                json.loads(path.read_text())
            except (OSError, UnicodeDecodeError, ValueError):
                damaged.append(step)
                break
    return damaged


def _os_error(error: BaseException) -> OSError | None:
    """The ``OSError`` behind ``error`` (itself or a cause), if any."""
    seen = set()
    while error is not None and id(error) not in seen:
        if isinstance(error, OSError):
            return error
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    return None


def _brief(error: BaseException, limit: int = 160) -> str:
    """``error``'s text on one line for a warning: up to TensorStore's pointer to its "full
    details" (the repr of a bound method), and at most ``limit`` characters, cut at a word."""
    text = " ".join(str(error).split())
    text = text.split(" See full TensorStore details")[0]
    if len(text) <= limit:
        return text
    return text[:limit].rsplit(" ", 1)[0] + " ..."
