"""The impure outer loop around the pure core of :mod:`stso_jax.training.core`.

:class:`Trainer` feeds the jitted ``step_fn``, records one metrics row per iteration, shows a
progress bar (loss, state cost, ESS), runs the periodic evaluation, writes checkpoints and the
run directory, and stops on a NaN/Inf or Ctrl-C with a checkpoint of the last good state.
:func:`train` is the Python equivalent of ``stso train``.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import time
from collections.abc import Callable

import jax
import numpy as np
from tqdm.auto import tqdm

from stso_jax.checkpoint import Checkpoints
from stso_jax.config import RunConfig, TrainConfig
from stso_jax.problem import Design, Problem
from stso_jax.rollout import batch_rollout
from stso_jax.sharding import replicated, rollout_mesh
from stso_jax.training import keys
from stso_jax.training.core import TrainState, make_train
from stso_jax.training.run_dir import RunDirectory, metric_columns

STATUSES = ("completed", "interrupted", "non_finite")


@dataclasses.dataclass
class TrainResult:
    """What a training session returns.

    Attributes:
        state: the last good :class:`~stso_jax.training.core.TrainState`.
        history: metrics history, column -> ``(iterations done,)`` float array (NaN where a
            column has no value, e.g. rows without a periodic evaluation).
        status: ``"completed"``, ``"interrupted"`` (Ctrl-C) or ``"non_finite"`` (NaN/Inf).
        message: one line saying how the session ended.
        run_dir: the run directory, or None.
        summary: the contents of ``summary.json`` when :func:`train` evaluated the run.
    """

    state: TrainState
    history: dict
    status: str
    message: str
    run_dir: pathlib.Path | None = None
    summary: dict | None = None

    @property
    def design(self) -> Design:
        return self.state.design

    @property
    def iterations(self) -> int:
        return int(self.state.iteration)


class Trainer:
    """Training of ``problem`` under ``config``, optionally into a run directory.

    Args:
        problem: the problem.
        config: the training config.
        run_dir: where to write ``metrics.csv`` and ``checkpoints/`` (and ``config.json`` if
            ``run_config`` is given); None keeps everything in memory. A fresh ``fit`` refuses
            a directory that already holds a run
            (:class:`~stso_jax.training.run_dir.RunExistsError`).
        run_config: the complete run config, written to ``config.json``.
        progress: show a progress bar.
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
        run_config: RunConfig | None = None,
        progress: bool = True,
        callback: Callable[[int, dict, TrainState], None] | None = None,
    ):
        self.problem, self.config = problem, config
        self.run_dir = None if run_dir is None else RunDirectory(run_dir)
        self.run_config = run_config
        self.progress, self.callback = progress, callback
        self.init_fn, self.step_fn = make_train(problem, config)
        shapes = jax.eval_shape(self.step_fn, jax.eval_shape(self.init_fn))[1]
        scalars = [k for k, v in shapes.items() if v.shape == () and k != "design_finite"]
        self.columns = metric_columns(
            scalars, problem.actuation.n_actuators, problem.grid.ndim, config.eval_every > 0
        )
        self._validate = None

    # -- state ------------------------------------------------------------------------------

    def init(self) -> TrainState:
        """The initial state (design from the seed's init key)."""
        return self.init_fn()

    def restore(self, step: int | None = None) -> tuple[TrainState, dict]:
        """``(state, history)`` from the run directory's checkpoint ``step`` (default latest)."""
        if self.run_dir is None:
            raise ValueError("restore needs a run_dir")
        with Checkpoints(self.run_dir.checkpoints, keep=self.config.keep_checkpoints) as ckpt:
            state, history = ckpt.restore(self.init(), step)
        return jax.device_put(state, replicated(rollout_mesh(self.config.devices))), history

    # -- the loop ---------------------------------------------------------------------------

    def fit(self, *, resume: bool = False) -> TrainResult:
        """Train up to ``config.iterations`` (from the latest checkpoint if ``resume``)."""
        config, run_dir = self.config, self.run_dir
        if resume:
            state, history = self.restore()
        else:
            state, history = self.init(), {c: [] for c in self.columns}
        if run_dir is not None:
            if not resume:
                run_dir.prepare()  # refuses to overwrite a run
            if self.run_config is not None and not resume:
                self.run_config.save(run_dir.config)
            run_dir.write_metrics(self.columns, history)
        ckpt = (
            None
            if run_dir is None
            else Checkpoints(run_dir.checkpoints, keep=config.keep_checkpoints)
        )
        start = int(state.iteration)
        saved = start
        offset = history["seconds"][-1] if history["seconds"] else 0.0
        clock = time.perf_counter()
        bar = tqdm(
            total=config.iterations,
            initial=start,
            desc=self.problem.name,
            disable=not self.progress,
            dynamic_ncols=True,
        )
        status, message = "completed", f"completed {config.iterations} iterations"

        def save(step):
            nonlocal saved
            if ckpt is None or step == saved:
                return
            window = history["state_cost_mean"][saved:step]
            ckpt.save(step, state, history, float(np.mean(window)) if window else math.inf)
            saved = step

        try:
            for i in range(start, config.iterations):
                validation = self._validation(state.design, i)
                # Wait for every device, not only the one metrics are read from: a program
                # dispatched while another device still runs the previous one can deadlock
                # XLA:CPU's in-process all-reduce (seen as a 40 s rendezvous abort under load).
                new_state, metrics = jax.block_until_ready(self.step_fn(state))
                metrics = jax.device_get(metrics)
                loss = float(metrics["loss"])
                if not math.isfinite(loss) or not bool(metrics["design_finite"]):
                    what = f"loss is {loss}" if not math.isfinite(loss) else "design has NaN/Inf"
                    save(i)
                    where = f"; the last good state (iteration {i}) is kept"
                    if ckpt is not None:
                        where += f" as checkpoint {i} in {ckpt.directory}"
                    status, message = "non_finite", f"stopped at iteration {i}: the {what}{where}"
                    break
                row = self._row(i, metrics, validation, offset + time.perf_counter() - clock)
                for column in self.columns:
                    history[column].append(row[column])
                state = new_state
                if run_dir is not None:
                    run_dir.append_metrics(self.columns, row)
                done = i + 1
                if done % config.checkpoint_every == 0 or done == config.iterations:
                    save(done)
                bar.set_postfix(
                    loss=f"{row['loss']:.3g}",
                    J=f"{row['state_cost_mean']:.3g}",
                    ess=f"{row['ess']:.1f}",
                    refresh=False,
                )
                bar.update(1)
                if self.callback is not None:
                    self.callback(i, row, state)
        except KeyboardInterrupt:
            # The interrupt may fall anywhere in an iteration's bookkeeping (history row,
            # state, CSV row): make history and metrics.csv hold exactly the state's rows.
            done = int(state.iteration)
            for column in history.values():
                del column[done:]
            if run_dir is not None:
                run_dir.write_metrics(self.columns, history)
            save(done)
            status = "interrupted"
            message = f"interrupted after {done} iterations"
            if ckpt is not None:
                message += f"; checkpoint {done} saved in {ckpt.directory}"
        finally:
            bar.close()
            if ckpt is not None:
                ckpt.close()
        arrays = {
            k: np.array([math.nan if v is None else v for v in vs], float)
            for k, vs in history.items()
        }
        return TrainResult(
            state, arrays, status, message, None if run_dir is None else run_dir.path
        )

    def _row(self, i: int, metrics: dict, validation, seconds: float) -> dict:
        row = {"iteration": i, "seconds": seconds}
        for column in self.columns:
            if column in metrics:
                row[column] = float(metrics[column])
        if self.config.eval_every > 0:
            mean, std = validation if validation is not None else (None, None)
            row["validation_state_cost_mean"] = mean
            row["validation_state_cost_std"] = std
        position = np.asarray(metrics["position"], float)
        for a in range(position.shape[0]):
            if position.shape[1] == 1:
                row[f"position_{a}"] = float(position[a, 0])
            else:
                for axis in range(position.shape[1]):
                    row[f"position_{a}_{'xyz'[axis]}"] = float(position[a, axis])
            row[f"width_{a}"] = float(metrics["width"][a])
        return row

    def _validation(self, design: Design, i: int):
        """``(mean, std)`` of the state cost on the validation noise every ``eval_every``."""
        every = self.config.eval_every
        if every == 0 or i % every:
            return None
        if self._validate is None:
            n = self.config.eval_rollouts
            mesh = rollout_mesh(self.config.devices)
            mesh = mesh if n % mesh.size == 0 else None
            key = keys.validation_key(self.config.seed)
            self._validate = jax.jit(
                lambda d: batch_rollout(self.problem, d, key, n, mesh=mesh).state_cost
            )
        costs = np.asarray(jax.device_get(jax.block_until_ready(self._validate(design))), float)
        return float(costs.mean()), float(costs.std())
