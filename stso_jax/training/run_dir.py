"""The run directory: its files, the lock of its one writer, and atomic writes.

    DIR/config.json        RunConfig: the problem, its config and the training config
    DIR/metrics.csv        one row per iteration (columns: :func:`metric_columns`)
    DIR/checkpoints/       orbax checkpoints, the latest few and the best
    DIR/evaluation.npz     the held-out evaluation of the trained design (and summary.json)
    DIR/summary.json       how the run ended, run facts and that evaluation's summary
    DIR/starts.json        the screening of initial designs (runs with ``starts`` > 1)
    DIR/eval-*.json|npz    further evaluations (``stso eval``), one pair per seed/checkpoint
    DIR/figures/*.png      ``stso plot``
    DIR/figures/figures.json  the names of the figures the library wrote there
    DIR/.lock              held by the one process writing the run (pid and host inside)

Guarantees (``docs/reliability.md``):

* one writer: every command that writes a run (train, resume, eval, plot) first takes an
  exclusive lock on ``DIR/.lock`` (``fcntl.flock``; the kernel drops it when the process dies,
  so a killed run never leaves a stale lock). A second writer is refused with the pid and host
  of the first, *before* anything is deleted or written;
* atomic files: every file is written to a temporary file in the same directory and renamed
  over the old one, so a crash or a full disk leaves the previous version or nothing, never a
  partial file; ``metrics.csv`` is rewritten whole (at most every few seconds, and at every
  checkpoint and at the end);
* no JSON file holds NaN or Infinity: a non-finite number is written as ``null``;
* nothing a user made is deleted: ``--force`` deletes only the run's own files listed above.

Failures of the file system (disk full, permission denied) raise
:class:`~stso_jax._files.RunIOError`, an ``OSError`` whose message names the file. This module
imports no JAX.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import pathlib
import re
import shutil
import socket
import sys
import time

from stso_jax._files import TEMPORARY_FILE, io_error, write_json, write_text
from stso_jax.config import load_json_object

try:
    import fcntl
except ImportError:  # not POSIX: runs are not locked
    fcntl = None

CONFIG = "config.json"
METRICS = "metrics.csv"
CHECKPOINTS = "checkpoints"
EVALUATION = "evaluation.npz"
SUMMARY = "summary.json"
STARTS = "starts.json"
FIGURES = "figures"
LOCK = ".lock"
EVAL_PREFIX = "eval-"
#: the names :meth:`RunDirectory.evaluation_paths` gives: the eval- files --force deletes
EVAL_FILE = re.compile(r"eval-seed\d+(-best|-step\d+)?(-r\d+)?\.(json|npz)")
#: the list of the figures the library wrote into ``figures/``: what ``--force`` deletes there
FIGURE_LIST = "figures.json"
#: the figures the library drew before runs kept :data:`FIGURE_LIST`: what --force deletes in
#: the ``figures/`` of a run without one (a fixed set: every figure since is listed)
FIGURES_BEFORE_LIST = (
    "actuators.png",
    "convergence.png",
    "field_snapshots.png",
    "final_slices.png",
    "final_snapshot.png",
    "heat2d_contours.png",
    "softlimb_rollout.gif",
    "softlimb_shapes.png",
    "spacetime.png",
    "spacetime_velocity.png",
)
RUN_ENTRIES = (CONFIG, METRICS, CHECKPOINTS, EVALUATION, SUMMARY, STARTS, FIGURES)
MODES = ("new", "force", "resume", "update")
#: a checkpoint's folder in ``checkpoints/``, or one a killed save left: what --force deletes
CHECKPOINT_FOLDER = re.compile(r"[0-9]+(\.orbax-checkpoint-tmp.*|\.damaged[0-9]*)?")

LEADING_COLUMNS = (
    "iteration",
    "loss",
    "state_cost_mean",
    "state_cost_std",
    "control_effort",
    "ess",
    "seconds",
)


class RunExistsError(ValueError):
    """The output directory already holds a run and neither resume nor force was asked for."""


class RunBusyError(ValueError):
    """Another live process holds the run directory's lock."""


# -- metrics.csv ----------------------------------------------------------------------------


def metric_columns(scalar_metrics, actuator_columns, validation: bool) -> list[str]:
    """``metrics.csv`` columns: :data:`LEADING_COLUMNS`, the update's other scalar metrics in
    alphabetical order, ``validation_state_cost_mean`` / ``_std`` when periodic evaluation is
    on (empty on rows without one), then the actuator parameters ``actuator_columns``
    (``position_0``, ``width_0``, ... in 1D; ``position_0_x``, ``position_0_y``, ... in 2D)."""
    others = sorted(set(scalar_metrics) - set(LEADING_COLUMNS))
    columns = [*LEADING_COLUMNS, *others]
    if validation:
        columns += ["validation_state_cost_mean", "validation_state_cost_std"]
    return columns + list(actuator_columns)


def _cell(value) -> str:
    if value is None or (isinstance(value, float) and value != value):
        return ""  # no value (a row without validation) or NaN
    return repr(value) if isinstance(value, float) else str(value)


# -- the lock -------------------------------------------------------------------------------


LOCK_ATTEMPTS, LOCK_WAIT = 25, 0.02  # a busy run is refused after half a second


class RunLock:
    """An exclusive, non-blocking lock on ``DIR/.lock`` for one process.

    The file holds the holder's pid, host and command; it is never deleted (deleting a lock
    file that another process has opened lets two processes lock two files).
    """

    def __init__(self, path):
        self.path = pathlib.Path(path)
        self._file = None

    def acquire(self, directory, *, elsewhere: str = "") -> None:
        """Take the lock, or :class:`RunBusyError` naming its holder (``elsewhere``: how the
        refused command could go on somewhere else, e.g. ", or choose another --out")."""
        if fcntl is None:
            return
        try:
            self._file = open(self.path, "a+")
        except OSError as error:
            raise io_error(error, self.path) from None
        for attempt in range(LOCK_ATTEMPTS):
            try:
                fcntl.flock(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError:
                # a reader's holder() holds a shared lock for an instant: try again; a
                # writer holds its lock for the whole command
                if attempt + 1 < LOCK_ATTEMPTS:
                    time.sleep(LOCK_WAIT)
                    continue
            self._file.seek(0)
            holder = self._file.read().strip() or "another process"
            self._file.close()
            self._file = None
            raise RunBusyError(
                f"{directory} is in use by {holder}; wait for it to finish or stop it "
                f"(Ctrl-C or kill PID: it saves a checkpoint){elsewhere}"
            ) from None
        self._file.seek(0)
        self._file.truncate()
        command = " ".join(os.path.basename(a) if i == 0 else a for i, a in enumerate(sys.argv))
        self._file.write(f"pid {os.getpid()} on host {socket.gethostname()} ({command[:200]})\n")
        self._file.flush()

    def release(self) -> None:
        if self._file is not None:
            fcntl.flock(self._file.fileno(), fcntl.LOCK_UN)
            self._file.close()
            self._file = None

    def holder(self) -> str | None:
        """Who holds the lock now (its pid, host and command), or None if nobody does or this
        object holds it itself; takes nothing (a reader's question)."""
        if fcntl is None or self._file is not None or not self.path.is_file():
            return None
        try:
            with open(self.path) as file:
                try:
                    fcntl.flock(file.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
                except OSError:
                    return file.read().strip() or "another process"
                fcntl.flock(file.fileno(), fcntl.LOCK_UN)
        except OSError:
            return None
        return None


# -- the directory ----------------------------------------------------------------------------


class RunDirectory:
    """Paths and files of the run directory ``path``; :meth:`open` is its life cycle."""

    def __init__(self, path):
        self.path = pathlib.Path(path)
        self._lock = RunLock(self.path / LOCK)
        self._metrics_written = -math.inf
        self.held = False  # inside open(): this process holds the lock

    config = property(lambda self: self.path / CONFIG)
    metrics = property(lambda self: self.path / METRICS)
    checkpoints = property(lambda self: self.path / CHECKPOINTS)
    evaluation = property(lambda self: self.path / EVALUATION)
    summary = property(lambda self: self.path / SUMMARY)
    figures = property(lambda self: self.path / FIGURES)

    def not_a_run(self) -> str:
        """Why the directory is not a run (it has no ``config.json``), for an error message."""
        if not self.path.exists():
            return f"{self.path} does not exist"
        return f"{self.path} is not a run directory (no {CONFIG})"

    def in_use_by(self) -> str | None:
        """The process that holds this directory now (e.g. a run training), or None."""
        return self._lock.holder()

    def holds_run(self) -> bool:
        """Whether any of the run's files is present."""
        return any((self.path / entry).exists() for entry in RUN_ENTRIES)

    def check_path(self) -> None:
        """``ValueError`` if the path is a file or lies below one."""
        if self.path.exists() and not self.path.is_dir():
            raise ValueError(f"out must be a directory, but {self.path} is a file")
        for parent in self.path.parents:
            if parent.exists():
                if not parent.is_dir():
                    raise ValueError(f"out {self.path} lies below {parent}, which is a file")
                break

    @contextlib.contextmanager
    def open(self, mode: str):
        """Hold the run directory for writing; ``mode``:

        * ``"new"`` — create it; refuse (:class:`RunExistsError`) if it holds a run;
        * ``"force"`` — create it; delete the run's own files (nothing else) if it holds one;
        * ``"resume"`` — it must hold a run (a run stopped before its first checkpoint
          resumes from the start);
        * ``"update"`` — it must hold a run (evaluation, figures).

        The lock is taken before anything is deleted or written and released on exit;
        :class:`RunBusyError` if another live process holds it.
        """
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.check_path()
        if mode == "update" and not self.config.is_file():
            raise ValueError(self.not_a_run())
        if mode == "resume" and not self.holds_run():
            raise ValueError(f"cannot resume: {self.path} holds no run")
        else:
            try:
                self.path.mkdir(parents=True, exist_ok=True)
            except OSError as error:
                raise io_error(error, self.path) from None
        if self.held:
            raise ValueError(f"{self.path} is already open in this process")
        new = mode in ("new", "force")  # a new run could go elsewhere; the others need this one
        self._lock.acquire(self.path, elsewhere=", or choose another --out" if new else "")
        self.held = True
        try:
            self._remove_unfinished_writes()
            if mode == "new":
                self.check_new()
            if mode == "force":
                self._check_config_is_a_runs()
                self.delete_run_files()
            yield self
        finally:
            self.held = False
            self._lock.release()

    def _remove_unfinished_writes(self) -> None:
        """Delete the temporary files of writes a killed command left (``.NAME.HEX.tmp.EXT``
        beside ``NAME``, :func:`~stso_jax._files.atomic_path`) in the run directory and
        ``figures/``: never a run's file, and no other writer can be using them now."""
        for folder in (self.path, self.figures):
            if folder.is_dir():
                for path in folder.iterdir():
                    if TEMPORARY_FILE.fullmatch(path.name) and path.is_file():
                        path.unlink(missing_ok=True)

    def check_new(self) -> None:
        """:class:`RunExistsError` if the directory holds a run (a new one may not start there)."""
        holder = self.in_use_by()
        if holder is not None:
            raise RunExistsError(
                f"{self.path} is in use by {holder}; wait for it to end, or choose another --out"
            )
        if self.holds_run():
            self._check_config_is_a_runs()
            raise RunExistsError(
                f"{self.path} already holds a run; continue it (stso train --resume "
                f"{self.path}, or resume=True in Python), overwrite it (--force, force=True) "
                "or choose another --out"
            )

    def owns(self, path) -> bool:
        """Whether ``path`` is one of the run's own files or folders (what :data:`RUN_ENTRIES`,
        the ``eval-`` files, ``figures/figures.json`` and the lock name, or lies in
        ``checkpoints/``): what another command must not write over."""
        try:
            parts = pathlib.Path(path).resolve().relative_to(self.path.resolve()).parts
        except ValueError:  # not inside the run directory
            return False
        if not parts:
            return True
        if parts[0] in (CHECKPOINTS, LOCK) or parts[:2] == (FIGURES, FIGURE_LIST):
            return True
        return len(parts) == 1 and (parts[0] in RUN_ENTRIES or bool(EVAL_FILE.fullmatch(parts[0])))

    def _check_config_is_a_runs(self) -> None:
        """``RunExistsError`` where files of a run's names are present but ``config.json`` is
        not a run's: missing, not JSON (a run writes it whole, at its start) or JSON no run
        wrote (no ``train_config``). --force deletes a run's files, and those are someone
        else's."""
        if not self.holds_run():
            return
        try:
            stored = json.loads(self.config.read_text())
        except FileNotFoundError:
            stored, why = None, "it is missing"
        except (OSError, ValueError):
            stored, why = None, "it is not JSON"
        else:
            why = "it has no train_config"
        if not (isinstance(stored, dict) and "train_config" in stored):
            names = ", ".join(e for e in RUN_ENTRIES if (self.path / e).exists())
            raise RunExistsError(
                f"{self.config} is not a stso run's ({why}): the files named as a run's here "
                f"({names}) may be yours, and --force would delete them; choose another --out"
            )

    def delete_run_files(self) -> None:
        """Delete the run's own files, nothing else: :data:`RUN_ENTRIES` but ``figures/`` and
        ``checkpoints/``, the checkpoints in ``checkpoints/`` (named by their step), the
        evaluations ``stso eval`` names (:meth:`evaluation_paths`), and in ``figures/``
        the files :data:`FIGURE_LIST` names (and it; a run without one: those of
        :data:`FIGURES_BEFORE_LIST`); ``figures/`` and ``checkpoints/`` themselves only if
        nothing else is left in them."""
        targets = [
            self.path / e
            for e in RUN_ENTRIES
            if e not in (FIGURES, CHECKPOINTS) and (self.path / e).is_file()  # not a folder
        ]
        targets += sorted(
            p for p in self.path.glob(f"{EVAL_PREFIX}*") if EVAL_FILE.fullmatch(p.name)
        )
        targets += self._own_figures()
        if self.checkpoints.is_dir():  # the checkpoints (STEP, STEP.orbax-checkpoint-tmp...)
            targets += [
                p
                for p in self.checkpoints.iterdir()
                if CHECKPOINT_FOLDER.fullmatch(p.name) and p.is_dir()
            ]
        try:
            for target in targets:
                if target.is_dir():
                    shutil.rmtree(target)
                elif target.exists():
                    target.unlink()
            for folder in (self.figures, self.checkpoints):
                if folder.is_dir() and not any(folder.iterdir()):
                    folder.rmdir()
        except OSError as error:
            raise io_error(error, self.path) from None

    def has_checkpoint(self) -> bool:
        return bool(self.checkpoint_steps())

    def checkpoint_steps(self) -> list[int]:
        """The steps of the checkpoints under ``checkpoints/``, sorted (read without orbax)."""
        return step_directories(self.checkpoints)

    # -- metrics.csv ------------------------------------------------------------------------

    def write_metrics(self, columns: list[str], history: dict, *, every: float = 0.0) -> None:
        """Rewrite ``metrics.csv`` with every row of ``history`` (column -> list), atomically;
        with ``every`` > 0, only if the last write is at least that many seconds ago."""
        now = time.monotonic()
        if every > 0 and now - self._metrics_written < every:
            return
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(columns)
        n_rows = len(history.get(columns[0], []))
        for i in range(n_rows):
            writer.writerow([_cell(history[c][i]) for c in columns])
        write_text(self.metrics, buffer.getvalue())
        self._metrics_written = now

    def read_metrics(self) -> dict:
        """Columns of ``metrics.csv`` as lists of floats (empty cells are NaN). A last line
        without its newline, or with too few cells (a file cut by a crash of an older
        version), is dropped."""
        if not self.metrics.is_file():
            raise ValueError(f"{self.path} has no {METRICS}")
        try:
            text = self.metrics.read_text(encoding="utf-8")
            rows = list(csv.reader(io.StringIO(text)))
        except (OSError, UnicodeDecodeError, csv.Error) as error:
            raise ValueError(f"{self.metrics} cannot be read: {error}") from None
        if not rows:
            raise ValueError(f"{self.metrics} is empty (no header)")
        header, body = rows[0], rows[1:]
        missing = [name for name in LEADING_COLUMNS if name not in header]
        if missing:
            raise ValueError(f"{self.metrics} has no column {missing[0]!r} (not a run's metrics)")
        if body and not text.endswith("\n"):
            body = body[:-1]
        parsed = []
        for number, row in enumerate(body):
            try:
                if len(row) != len(header):
                    raise ValueError
                parsed.append([float(cell) if cell != "" else math.nan for cell in row])
            except ValueError:
                if number == len(body) - 1:
                    break  # a cut last row
                raise ValueError(f"{self.metrics} row {number + 2} is malformed") from None
        return {name: [row[j] for row in parsed] for j, name in enumerate(header)}

    # -- summaries and evaluations ---------------------------------------------------------

    def _own_figures(self) -> list[pathlib.Path]:
        """The files in ``figures/`` the library drew (never a folder)."""
        listed = self.read_figure_list()
        names = FIGURES_BEFORE_LIST if listed is None else [*listed, FIGURE_LIST]
        return [p for p in (self.figures / name for name in names) if p.is_file()]

    def _figure_record(self) -> dict | None:
        """:data:`FIGURE_LIST` as a dict; None if there is none, {} if it is damaged."""
        path = self.figures / FIGURE_LIST
        if not path.is_file():
            return None
        try:
            return load_json_object(path, "figure list")
        except ValueError:
            return {}

    def read_figure_list(self, record: dict | None = None) -> list[str] | None:
        """The names :data:`FIGURE_LIST` holds (or ``record``, read already); None if there is
        none, [] if it is damaged (nothing then is taken for the library's)."""
        record = self._figure_record() if record is None else record
        if record is None:
            return None
        names = record.get("figures")
        if not isinstance(names, list):
            return []
        # plain file names only: nothing outside figures/ is ever deleted
        return [
            n
            for n in names
            if isinstance(n, str) and n not in ("", ".", "..") and pathlib.Path(n).name == n
        ]

    def record_figures(self, paths, iteration: int) -> None:
        """Add the figures among ``paths`` that lie in ``figures/`` to :data:`FIGURE_LIST`,
        with the training iteration of the design they were all drawn of."""
        figures = self.figures.resolve()
        names = {pathlib.Path(p).name for p in paths if pathlib.Path(p).resolve().parent == figures}
        names.update(self.read_figure_list() or [])
        write_json(self.figures / FIGURE_LIST, {"figures": sorted(names), "iteration": iteration})

    def figures_of(self, iteration: int, *, or_unrecorded: bool = False) -> bool:
        """Whether every figure :data:`FIGURE_LIST` names is there and they were last drawn of
        the design after ``iteration`` iterations (``or_unrecorded``: also where the list, of
        a version that did not record it, names no iteration)."""
        record = self._figure_record()
        names = self.read_figure_list(record)
        if not names or not all((self.figures / n).is_file() for n in names):
            return False
        drawn = record.get("iteration")
        return drawn == iteration or (or_unrecorded and drawn is None)

    def write_summary(self, summary: dict) -> None:
        write_json(self.summary, summary)

    def write_starts(self, report: dict) -> None:
        write_json(self.path / STARTS, report)

    def read_starts(self) -> dict:
        """``starts.json`` as a dict ({} if the run screened no starts)."""
        path = self.path / STARTS
        return load_json_object(path, "starts") if path.exists() else {}

    def read_summary(self) -> dict:
        """``summary.json`` as a dict ({} if there is none)."""
        if not self.summary.exists():
            return {}
        return load_json_object(self.summary, "summary")

    def evaluation_paths(self, seed: int, checkpoint, rollouts: int | None):
        """``(json, npz)`` paths of ``stso eval`` with evaluation seed ``seed``, checkpoint
        ``"latest"``, ``"best"`` or a step, and ``rollouts`` (None: the run's default), e.g.
        ``eval-seed2.json``, ``eval-seed2-best-r4000.json``."""
        name = f"{EVAL_PREFIX}seed{seed}"
        if checkpoint != "latest":
            name += f"-{checkpoint if checkpoint == 'best' else f'step{checkpoint}'}"
        if rollouts is not None:
            name += f"-r{rollouts}"
        return self.path / f"{name}.json", self.path / f"{name}.npz"


def step_directories(directory: pathlib.Path) -> list[int]:
    """The steps of the checkpoint directories (named by their step) in ``directory``, sorted;
    [] if it does not exist."""
    if not directory.is_dir():
        return []
    return sorted(int(p.name) for p in directory.iterdir() if p.name.isdigit() and p.is_dir())
