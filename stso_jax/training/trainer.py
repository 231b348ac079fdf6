"""The impure outer loop around the pure core of :mod:`stso_jax.training.core`.

:class:`Trainer` compiles the jitted ``step_fn`` (saying so), feeds it, records one metrics row
per iteration, shows a progress bar (loss, state cost, ESS), runs the periodic validation,
writes checkpoints and ``metrics.csv``, and ends in one of three ways:

* ``completed`` — all iterations done, the final state checkpointed;
* ``interrupted`` — SIGINT, SIGTERM or SIGHUP (:mod:`stso_jax.training.signals`) or Ctrl-C:
  the last completed iteration is checkpointed (nothing, if the screening of starts had not
  finished: a run that screens starts has no state worth keeping before it has chosen one);
* ``non_finite`` — the guard of :mod:`stso_jax.training.core` (which undoes or skips a bad
  update and halves the learning rates) intervened more than ``max_skips`` times with no
  update kept in between. The state the guard kept — the last design whose rollouts were
  fine — is saved as the latest checkpoint.

With ``config.starts`` > 1 a fresh run first screens that many initial designs and trains
from the best (:mod:`stso_jax.training.starts`), so its first ``start_iterations`` rows repeat
that start's screening exactly; the scores go to ``starts.json``.

The best checkpoint is chosen among those every ``checkpoint_every`` iterations and the final
one, by the mean training state cost over the ``checkpoint_every`` iterations before it, so an
interrupted and resumed run picks the same best checkpoint as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import pathlib
import sys
import time
from collections.abc import Callable

import jax
import numpy as np
from tqdm.auto import tqdm

from stso_jax import keys
from stso_jax.config import TrainConfig
from stso_jax.problem import Design, Problem
from stso_jax.rollouts import RolloutOptions, batch_rollout
from stso_jax.sharding import replicated, rollout_mesh
from stso_jax.training import signals, starts
from stso_jax.training.checkpoints import Checkpoints
from stso_jax.training.core import TrainState, make_train
from stso_jax.training.devices import rollout_device_count
from stso_jax.training.run_dir import RunDirectory, metric_columns
from stso_jax.training.summary import divergence_clause

METRICS_EVERY = 2.0  # seconds between rewrites of metrics.csv


@dataclasses.dataclass
class TrainResult:
    """What a training session returns.

    Attributes:
        state: the last good :class:`~stso_jax.training.core.TrainState` (None when no design
            of the run gave a finite loss, or a signal stopped it before its first iteration).
        history: metrics history, column -> ``(rows,)`` float array, one row per iteration of
            ``state`` (NaN where a column has no value, e.g. rows without validation).
        status: ``"completed"``, ``"interrupted"`` or ``"non_finite"``.
        message: one line saying how the session ended.
        run_dir: the run directory, or None.
        summary: the run's ``summary.json`` contents, when :func:`~stso_jax.train` wrote it.
        checkpoint: the step of the checkpoint that holds ``state`` (None without one).
        starts: the screening of starts of this session (what ``starts.json`` holds: the
            scores, the chosen start, the actuators each start reached), or None.
    """

    state: TrainState | None
    history: dict
    status: str
    message: str
    run_dir: pathlib.Path | None = None
    summary: dict | None = None
    checkpoint: int | None = None
    starts: dict | None = None

    @property
    def design(self) -> Design | None:
        return None if self.state is None else self.state.design

    @property
    def iterations(self) -> int:
        return 0 if self.state is None else int(self.state.iteration)


def actuator_columns(problem: Problem) -> list[str]:
    """One ``metrics.csv`` column per number of the actuator parameters, from the shapes of a
    fresh design: ``name_i`` for ``(N,)`` and ``(N, 1)`` parameters, ``name_i_x``,
    ``name_i_y``, ... for ``(N, d)``."""
    shapes = jax.eval_shape(problem.init_design, jax.random.key(0))["actuators"]
    columns = []
    for name, shape in shapes.items():
        columns += [label for label, _ in _parameter_cells(name, shape.shape)]
    return columns


def _parameter_cells(name: str, shape) -> list[tuple[str, tuple]]:
    """``(column, index)`` of each number of an actuator parameter of ``shape``."""
    if len(shape) == 1 or (len(shape) == 2 and shape[1] == 1):
        return [(f"{name}_{i}", (i,) if len(shape) == 1 else (i, 0)) for i in range(shape[0])]
    if len(shape) == 2:
        return [
            (f"{name}_{i}_{'xyz'[k] if shape[1] <= 3 else k}", (i, k))
            for i in range(shape[0])
            for k in range(shape[1])
        ]
    return [
        (f"{name}_{i}_{'_'.join(map(str, index))}", (i, *index))
        for i in range(shape[0])
        for index in np.ndindex(*shape[1:])
    ]


class Trainer:
    """Training of ``problem`` under ``config``, optionally into a run directory.

    Args:
        problem: the problem.
        config: the training config.
        run_dir: a :class:`~stso_jax.training.run_dir.RunDirectory` (or path) for
            ``metrics.csv`` and ``checkpoints/``; None keeps everything in memory. ``fit``
            uses it as it is if the caller holds it open (:meth:`RunDirectory.open`, what
            :func:`stso_jax.train` does), else opens it itself: a fresh ``fit`` refuses a
            directory that holds a run, and every ``fit`` one that another process uses.
        progress: show a progress bar and say when it compiles.
        callback: ``callback(iteration, row, state)`` after each iteration (row: that
            iteration's metrics; state: after its update). Raising ``KeyboardInterrupt`` in it
            acts as Ctrl-C.
    """

    def __init__(
        self,
        problem: Problem,
        config: TrainConfig,
        *,
        run_dir=None,
        progress: bool = True,
        callback: Callable[[int, dict, TrainState], None] | None = None,
    ):
        self.problem, self.config = problem, config
        if run_dir is not None and not isinstance(run_dir, RunDirectory):
            run_dir = RunDirectory(run_dir)
        self.run_dir = run_dir
        self.progress, self.callback = progress, callback
        self.init_fn, self.step_fn = make_train(problem, config)
        # traced once: the metrics' shapes name the columns, and compiling lowers this trace
        # (tracing a large problem's update takes seconds; eval_shape then lower traced twice)
        self.traced_step = self.step_fn.trace(jax.eval_shape(self.init_fn))
        shapes = self.traced_step.out_info[1]
        scalars = [k for k, v in shapes.items() if v.shape == ()]
        self.columns = metric_columns(scalars, actuator_columns(problem), config.eval_every > 0)
        self._validate = None
        #: the checkpoint the last :meth:`fit` resumed from (None: it started afresh)
        self.resumed_from: int | None = None

    # -- state ------------------------------------------------------------------------------

    def init(self) -> TrainState:
        """The initial state (design from the seed's init key)."""
        return self.init_fn()

    def restore(self, step: int | None = None) -> tuple[TrainState, dict]:
        """``(state, history)`` from the run directory's checkpoint ``step`` (default: the
        latest intact one)."""
        if self.run_dir is None:
            raise ValueError("restore needs a run_dir")
        # a writer only while this process holds the run (fit): from a notebook beside a
        # training process, a reader, which deletes nothing (not that process's save under way)
        keep, read_only = self.config.keep_checkpoints, not self.run_dir.held
        with Checkpoints(self.run_dir.checkpoints, keep=keep, read_only=read_only) as ckpt:
            state, history = ckpt.restore(self.init(), step)
        missing = [c for c in self.columns if c not in history]
        if missing:
            raise ValueError(
                f"checkpoint of {self.run_dir.path} lacks the metrics {', '.join(missing)}: it "
                "was written by another problem or training config"
            )
        history = {c: list(history[c]) for c in self.columns}
        mesh = rollout_mesh(rollout_device_count(self.config.rollouts, self.config.devices))
        return jax.device_put(state, replicated(mesh)), history

    # -- the loop ---------------------------------------------------------------------------

    def fit(self, *, resume: bool = False) -> TrainResult:
        """Train up to ``config.iterations`` (from the latest checkpoint if ``resume``)."""
        with contextlib.ExitStack() as stack:
            if self.run_dir is not None and not self.run_dir.held:
                stack.enter_context(self.run_dir.open("resume" if resume else "new"))
            stack.enter_context(signals.handled())
            return self._fit(resume, stack)

    def _fit(self, resume: bool, stack: contextlib.ExitStack) -> TrainResult:
        config, run_dir = self.config, self.run_dir
        self.resumed_from = None
        if resume and (run_dir is None or run_dir.has_checkpoint()):
            state, history = self.restore()
            done = int(state.iteration)
            self.resumed_from = done
            if done > config.iterations:
                raise ValueError(
                    f"iterations must be >= {done} to resume this run (it has done {done}), got "
                    f"{config.iterations}"
                )
            if self.progress and run_dir is not None and not signals.hung_up():
                print(
                    f"{self.problem.name}: resuming from checkpoint {done} of "
                    f"{config.iterations} iterations",
                    file=sys.stderr,
                    flush=True,
                )
        else:  # a new run, or one stopped before its first checkpoint: from the start
            state, history = self.init(), {c: [] for c in self.columns}
        ckpt = None
        if run_dir is not None:
            ckpt = stack.enter_context(
                Checkpoints(run_dir.checkpoints, keep=config.keep_checkpoints)
            )
            run_dir.write_metrics(self.columns, history)
        loop = _Loop(self, state, history, ckpt)
        return loop.run()

    def _row(self, i: int, metrics: dict, validation, seconds: float) -> dict:
        row = {"iteration": i, "seconds": seconds}
        for column in self.columns:
            if column in metrics:
                row[column] = float(metrics[column])
        if self.config.eval_every > 0:
            mean, std = validation if validation is not None else (math.nan, math.nan)
            row["validation_state_cost_mean"] = mean
            row["validation_state_cost_std"] = std
        for key, value in metrics.items():
            if key.startswith("actuator_"):
                value = np.asarray(value, float)
                for label, index in _parameter_cells(key.removeprefix("actuator_"), value.shape):
                    row[label] = float(value[index])
        return row

    def _validation(self, design: Design, i: int):
        """``(mean, std)`` of the state cost on the validation noise every ``eval_every``."""
        every = self.config.eval_every
        if every == 0 or i % every:
            return None
        if self._validate is None:
            n = self.config.eval_rollouts
            count = rollout_device_count(n, None)
            mesh = rollout_mesh(count)
            key = keys.validation_key(self.config.seed)
            self._validate = jax.jit(
                lambda d: batch_rollout(self.problem, d, key, n, mesh=mesh).state_cost
            )
        costs = np.asarray(jax.device_get(jax.block_until_ready(self._validate(design))), float)
        return float(costs.mean()), float(costs.std())


class _Loop:
    """One session of :meth:`Trainer.fit`: the iterations, the saves and how it ends."""

    def __init__(self, trainer: Trainer, state: TrainState, history: dict, ckpt):
        self.trainer, self.config = trainer, trainer.config
        self.state, self.history, self.ckpt = state, history, ckpt
        self.evaluated_design = state.design  # the design the latest iteration's rollouts ran
        self.start = int(state.iteration)
        self.bar = None
        self.starts = None  # the screening's report, once done

    # -- saving -----------------------------------------------------------------------------

    def score(self, step: int) -> float:
        """Mean training state cost over the ``checkpoint_every`` iterations before ``step``,
        for the checkpoints that take part in choosing the best one; +inf for the others."""
        every = self.config.checkpoint_every
        if step % every and step != self.config.iterations:
            return math.inf
        window = self.history["state_cost_mean"][max(0, step - every) : step]
        return float(np.mean(window)) if window else math.inf

    def save(self, state: TrainState) -> int | None:
        """Checkpoint ``state`` with the history rows before it; returns its step."""
        if self.ckpt is None:
            return None
        step = int(state.iteration)
        rows = {c: v[:step] for c, v in self.history.items()}
        self.ckpt.save(step, state, rows, self.score(step))
        self.trainer.run_dir.write_metrics(self.trainer.columns, rows)
        return step

    # -- the iterations ---------------------------------------------------------------------

    def run(self) -> TrainResult:
        trainer, config = self.trainer, self.config
        if self.start >= config.iterations:  # trained already (resumed for its evaluation)
            return self.finish("completed")
        try:
            # the first signal waits for the compile to end (interrupting XLA's lowering midway
            # can crash the interpreter when it exits); a second one stops it at once
            with signals.soft():
                step_fn = self.compile()
        except KeyboardInterrupt:
            return self.stopped_before_iterating("compiling the update")
        if signals.stop_requested():
            return self.stopped_before_iterating("compiling the update")
        if self.start == 0 and config.starts > 1:  # a fresh run chooses its start first
            try:
                with signals.soft():
                    self.state = self.screen(step_fn)
            except KeyboardInterrupt:
                self.state = None
            if self.state is None:  # nothing chosen, so no state worth saving
                return self.stopped_before_iterating(f"screening {config.starts} starts")
        offset = self.history["seconds"][-1] if self.history["seconds"] else 0.0
        clock = time.perf_counter()
        self.bar = tqdm(
            total=config.iterations,
            initial=self.start,
            desc=trainer.problem.name,
            disable=not trainer.progress,
            dynamic_ncols=True,
        )
        status = "completed"
        try:
            with signals.soft():
                for i in range(self.start, config.iterations):
                    if signals.stop_requested():
                        status = "interrupted"
                        break
                    validation = trainer._validation(self.state.design, i)
                    # Wait for every device, not only the one metrics are read from: a program
                    # dispatched while another device still runs the previous one can
                    # deadlock XLA:CPU's in-process all-reduce.
                    new_state, metrics = jax.block_until_ready(step_fn(self.state))
                    metrics = jax.device_get(metrics)
                    seconds = offset + time.perf_counter() - clock
                    row = trainer._row(i, metrics, validation, seconds)
                    self.advance(i, row, new_state)
                    if int(self.state.skips) > config.max_skips:
                        status = "non_finite"
                        break
        except KeyboardInterrupt:
            status = "interrupted"
        finally:
            self.close_bar()
        if status == "completed" and not any(math.isfinite(v) for v in self.history["loss"]):
            # fewer iterations than max_skips, every one undone: the guard never gave up, but
            # no design of the run ever had finite rollouts
            status = "non_finite"
        return self.finish(status)

    def screen(self, step_fn) -> TrainState | None:
        """Screen ``config.starts`` initial designs (:mod:`stso_jax.training.starts`); the fresh
        state of the chosen one, or None if a signal asked to stop. Writes ``starts.json``."""
        trainer, config = self.trainer, self.config
        count = config.starts
        self.bar = tqdm(
            total=config.start_iterations * count,
            desc=f"{trainer.problem.name}: screening {count} starts",
            disable=not trainer.progress,
            dynamic_ncols=True,
        )
        try:
            report = starts.screen(
                trainer.problem,
                config,
                trainer.init_fn,
                step_fn,
                on_step=self.update_bar,
                should_stop=signals.stop_requested,
            )
        except starts.Stopped:
            return None
        finally:
            self.close_bar()
        self.starts = report
        if trainer.run_dir is not None:
            trainer.run_dir.write_starts(report)
        chosen = report["chosen"]
        if trainer.progress and not signals.hung_up():
            listed = ", ".join(f"{score:.4g}" for score in report["scores"])
            print(
                f"{trainer.problem.name}: start {chosen} of {count} chosen (mean state cost over "
                f"the second half of {config.start_iterations} iterations: {listed})",
                file=sys.stderr,
                flush=True,
            )
        return trainer.init_fn(starts.start_design(trainer.problem, config.seed, chosen))

    def stopped_before_iterating(self, doing: str) -> TrainResult:
        """How a session ends that a signal stopped while ``doing`` (compiling, screening
        starts), before its first iteration: nothing new to save. Resuming goes on from the
        latest checkpoint, or runs from the start (the same screening, the same choice)."""
        run_dir = self.trainer.run_dir
        message = (
            f"interrupted ({signals.signal_name()}) while {doing}, before iteration "
            f"{self.start}; nothing new was saved"
        )
        history = {k: np.array(v, float) for k, v in self.history.items()}
        path = None if run_dir is None else run_dir.path
        if self.start == 0:  # nothing trained yet
            return TrainResult(None, history, "interrupted", message, path)
        checkpoint = None if self.ckpt is None else self.start
        return TrainResult(self.state, history, "interrupted", message, path, checkpoint=checkpoint)

    def advance(self, i: int, row: dict, new_state: TrainState) -> None:
        for column in self.trainer.columns:
            self.history[column].append(row[column])
        self.evaluated_design = self.state.design
        self.state = new_state
        done = i + 1
        run_dir = self.trainer.run_dir
        if run_dir is not None:
            if done % self.config.checkpoint_every == 0:
                self.save(new_state)
            else:
                run_dir.write_metrics(self.trainer.columns, self.history, every=METRICS_EVERY)
        self.update_bar(row)
        if self.trainer.callback is not None:
            self.trainer.callback(i, row, new_state)

    def finish(self, status: str) -> TrainResult:
        """Truncate the history to the kept state, checkpoint it, say how the run ended."""
        config, run_dir = self.config, self.trainer.run_dir
        where = f" in {self.ckpt.directory}" if self.ckpt is not None else ""
        if status == "non_finite":
            kept, message = self.keep_last_good()
        else:
            kept = self.state
            done = int(kept.iteration)
            for column in self.history.values():
                del column[done:]
            with signals.critical(absorb=True):  # the session ends here anyway
                step = self.save(kept)
            if status == "completed":
                message = f"completed {config.iterations} iterations"
            else:
                message = f"interrupted ({signals.signal_name()}) after {done} iterations"
                if step is not None:
                    message += f"; checkpoint {step} saved{where}"
        arrays = {k: np.array(v, float) for k, v in self.history.items()}
        checkpoint = None if kept is None or self.ckpt is None else int(kept.iteration)
        path = None if run_dir is None else run_dir.path
        return TrainResult(
            kept, arrays, status, message, path, checkpoint=checkpoint, starts=self.starts
        )

    def keep_last_good(self) -> tuple[TrainState | None, str]:
        """After the guard gave up: the state it kept (its design's rollouts were fine, unless
        no iteration of the run ever had a finite loss) saved as the latest checkpoint."""
        i = int(self.state.iteration) - 1
        last = {c: self.history[c][-1] for c in ("loss", "state_cost_mean", "undone")}
        if not math.isfinite(last["loss"]) or not math.isfinite(last["state_cost_mean"]):
            what = "the loss was not finite"
        elif last["undone"]:
            what = f"the state cost jumped above {self.config.max_cost_jump:g}x its average"
        else:
            what = "the gradient or the updated design was not finite"
        skips = int(self.state.skips)
        if skips > self.config.max_skips:
            message = (
                f"stopped at iteration {i}: {what}, and the guard had to intervene "
                f"{skips} time(s) with no update kept in between "
                f"(max_skips={self.config.max_skips})"
            )
        else:  # the last iteration came first
            message = f"ended at iteration {i}: {what} in every iteration of the run"
        never = not any(math.isfinite(v) for v in self.history["loss"])
        if never:
            message += "; no design of this run gave a finite loss, none is kept"
            design = jax.device_get(self.state.design)  # the initial design, never replaced
            message += _why_never_finite(
                self.trainer.problem, design, self.config.seed, self.config.rollouts
            )
        elif what == "the loss was not finite":
            # iteration i's rollouts again, and the same noise without control: if that
            # diverges on the same paths, the dynamics are to blame, not the design
            n = self.config.rollouts
            key = keys.train_key(self.config.seed, i)
            costs = _state_costs(self.trainer.problem, self.evaluated_design, key, n)
            if costs is not None:
                message += divergence_clause(*costs, f"iteration {i}'s {n} rollouts")
        with signals.critical(absorb=True):  # the session ends here anyway
            if never:
                for column in self.history.values():
                    column.clear()
                if self.ckpt is not None:
                    for step in self.ckpt.all_steps():
                        self.ckpt.delete(step)
                    self.trainer.run_dir.write_metrics(self.trainer.columns, self.history)
                return None, message
            step = self.save(self.state)
        if step is None:
            return self.state, message + "; the last good design is kept"
        return self.state, (
            f"{message}; the last good design is kept as checkpoint {step} in {self.ckpt.directory}"
        )

    # -- compiling and the progress bar -----------------------------------------------------

    def compile(self):
        """The compiled ``step_fn``, saying so on the terminal (compiling takes seconds)."""
        trainer = self.trainer
        say = trainer.progress and not signals.hung_up()
        if say:
            print(
                f"{trainer.problem.name}: compiling the update ...",
                end="",
                file=sys.stderr,
                flush=True,
            )
        clock = time.perf_counter()
        compiled = trainer.traced_step.lower().compile()
        if say and not signals.hung_up():  # a SIGHUP meanwhile: the terminal is gone
            try:
                print(f" {time.perf_counter() - clock:.1f} s", file=sys.stderr, flush=True)
            except OSError:
                pass
        return compiled

    def update_bar(self, row: dict) -> None:
        if self.bar is None or self.bar.disable:
            return
        if signals.hung_up():
            self.close_bar()
            return
        try:
            self.bar.set_postfix(
                loss=f"{row['loss']:.3g}",
                J=f"{row['state_cost_mean']:.3g}",
                ess=f"{row['ess']:.1f}",
                refresh=False,
            )
            self.bar.update(1)
        except OSError:  # the terminal went away
            self.close_bar()

    def close_bar(self) -> None:
        if self.bar is not None:
            try:
                self.bar.close()
            except OSError:
                pass
            self.bar = None


def _state_costs(problem: Problem, design: Design, key, n_rollouts: int):
    """``(controlled, uncontrolled)`` state costs ``(n_rollouts,)`` of ``design`` on the noise
    of the training key ``key`` (the uncontrolled system with ``design``'s physics, if any),
    the rollouts that iteration ran; None if that cannot be told. A diagnosis on the way out of
    a run that went bad: a few seconds of compiling, only there."""
    try:
        with signals.soft():

            def both(k):
                return tuple(
                    batch_rollout(
                        problem, design, k, n_rollouts, options=RolloutOptions(controlled=c)
                    ).state_cost
                    for c in (True, False)
                )

            return tuple(np.asarray(c) for c in jax.jit(both)(key))
    except (Exception, KeyboardInterrupt):  # a diagnosis only: the run ends as it was going to
        return None


def _why_never_finite(problem: Problem, design: Design, seed: int, n_rollouts: int) -> str:
    """Where a run that never had a finite loss went wrong: whether the uncontrolled system
    is finite on iteration 0's ``n_rollouts`` rollouts (its noise); "" if that cannot be
    told."""
    costs = _state_costs(problem, design, keys.train_key(seed, 0), n_rollouts)
    if costs is None:
        return ""
    bad = int(np.sum(~np.isfinite(costs[1])))
    if bad == 0:
        return (
            f" (the uncontrolled system is finite on iteration 0's {n_rollouts} rollouts, the "
            "same noise, so the controlled rollouts of the initial design overflow: the "
            "control's forcing drives the state where the step is unstable; try a smaller "
            "actuator gain, a policy that starts from zero output (zero_init_output=True for "
            "stso.MLP, CNN and ModalMLP) or a smaller dt)"
        )
    if bad < n_rollouts:
        return divergence_clause(*costs, f"iteration 0's {n_rollouts} rollouts")
    return (
        f" (the uncontrolled rollouts' state cost is not finite either, on all {n_rollouts} "
        "of iteration 0's rollouts: the dynamics diverge by themselves, e.g. a time step too "
        "large for the explicit part of the step or a coefficient of the wrong sign, or the "
        "cost or initial state is not finite)"
    )
