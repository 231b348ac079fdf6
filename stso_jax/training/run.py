"""Runs: :func:`train`, :func:`evaluate_run`, :func:`plot_run` and :func:`load_run`.

A run is a problem (a registered name, a reference ``module:attr`` / ``file.py:attr``, a
factory, or a :class:`~stso_jax.problem.Problem` object), a
:class:`~stso_jax.training.run_config.RunConfig`, and optionally a run directory
(:mod:`stso_jax.training.run_dir`) that holds its config, metrics, checkpoints, evaluations
and figures. These functions are the run directory's life cycle: each opens it (taking its
lock) before it reads or writes anything, and everything ``stso`` does goes through them.

A run of a registered or referenced problem can be evaluated, plotted and resumed from a
fresh process (``stso eval``, ``stso plot``, ``stso train --resume``); a run of a Problem
object only from Python, by passing the same object again (``problem=``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import pathlib
import sys
import warnings

import jax

from stso_jax import _checks, keys
from stso_jax import config as configs
from stso_jax._files import write_json
from stso_jax.baselines import lq_gaps, lq_model
from stso_jax.baselines.linear_model import TooLarge
from stso_jax.config import BASELINES, LQ_PROBLEMS, TrainConfig, load_json_object
from stso_jax.evaluation import Evaluation, evaluate
from stso_jax.plotting import draw_run_figures
from stso_jax.problem import Problem
from stso_jax.problems import registry
from stso_jax.training import signals
from stso_jax.training.checkpoints import Checkpoints
from stso_jax.training.core import TrainState, make_train
from stso_jax.training.devices import rollout_device_count, use_devices
from stso_jax.training.fingerprint import (
    check_fingerprint,
    fingerprint,
    iterations_done,
    probe,
    resumed_config,
    trained_with,
)
from stso_jax.training.preflight import as_config, check_memory, check_problem
from stso_jax.training.run_config import RunConfig
from stso_jax.training.run_dir import RunDirectory
from stso_jax.training.summary import (
    divergence_clause,
    evaluation_summary,
    not_finite_evaluation,
    readable_summary,
    run_summary,
    session_of,
    warn_about_design,
    warn_other_devices,
)
from stso_jax.training.trainer import Trainer, TrainResult


class NonFiniteResult(_checks.NumericalError):
    """An evaluation gave a non-finite state cost or control effort."""


@dataclasses.dataclass
class Run:
    """A run directory read back (:func:`load_run`).

    Attributes:
        path: the run directory.
        config: its :class:`~stso_jax.training.run_config.RunConfig`.
        problem: the built :class:`~stso_jax.problem.Problem`.
        state: the :class:`~stso_jax.training.core.TrainState` of the loaded checkpoint.
        checkpoint: that checkpoint's step.
        history: ``metrics.csv`` as column -> list of floats.
        summary: ``summary.json`` ({} if absent).
    """

    path: pathlib.Path
    config: RunConfig
    problem: Problem
    state: TrainState
    checkpoint: int
    history: dict
    summary: dict

    @property
    def design(self):
        """The design of the loaded checkpoint, ``{"policy", "actuators"}`` (``state.design``):
        what :func:`~stso_jax.evaluate` takes with :attr:`problem`."""
        return self.state.design


# -- train ----------------------------------------------------------------------------------


def train(
    problem=None,
    config: TrainConfig | None = None,
    *,
    problem_config=None,
    out=None,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    evaluate_after: bool = True,
    plot: bool = True,
    callback=None,
    **overrides,
) -> TrainResult:
    """Train a problem; with ``out``, into a run directory that is then evaluated on held-out
    noise and plotted.

    Args:
        problem: a registered name (``"heat1d"``), a reference (``"my_ac.py:build"``,
            ``"my_lab.problems:build"``), a factory ``build(config) -> Problem``, or a
            :class:`~stso_jax.problem.Problem` object (then ``problem_config`` must be None;
            resume, evaluate and plot its run by passing the same object again). Default:
            the run's own when resuming, else ``"heat1d"``.
        config: training config; default: the problem's training defaults.
        problem_config: the problem's config dataclass; default: its default config.
        out: run directory (None: train in memory, no evaluation or figures).
        resume: continue the run in ``out`` from its latest checkpoint, or from the start if
            it was stopped before its first one (its ``config.json`` is the config; only
            ``iterations`` may change, to no fewer than the run has done, and ``devices``).
        force: overwrite an existing run in ``out`` (only the run's own files are deleted).
        progress: show progress (compiling, iterations, evaluation).
        evaluate_after, plot: with ``out``, evaluate the final design and draw the figures.
        callback: as :class:`~stso_jax.training.trainer.Trainer`.
        **overrides: any field of the problem config or the training config by name, e.g.
            ``iterations=200, kappa=500.0, policy_lr=3e-4`` (``optimizer.b2`` as
            ``**{"optimizer.b2": 0.99}``).
    Returns:
        the :class:`~stso_jax.training.trainer.TrainResult` (``summary`` set with ``out``).
    Raises:
        stso_jax._checks.InputError: (a ``ValueError``) for bad input, before anything is
            compiled.
    """
    if resume and force:
        raise _checks.InputError("resume and force exclude each other")
    if out is not None and not isinstance(out, (str, os.PathLike)):
        raise _checks.InputError(f"out must be a path (str or pathlib.Path) or None, got {out!r}")
    if config is not None and not isinstance(config, TrainConfig):
        raise _checks.InputError(
            f"config must be a stso_jax.TrainConfig or None, got {type(config).__name__} "
            "(a problem's config goes to problem_config)"
        )
    if callback is not None and not callable(callback):
        raise _checks.InputError(f"callback must be callable or None, got {callback!r}")
    run_dir = None if out is None else RunDirectory(out)
    with _checks.as_input_error():
        if resume and run_dir is None:
            raise ValueError("resume needs out (the run directory)")
        run_config, built = _run_config(problem, config, problem_config, run_dir, resume, overrides)
        use_devices(run_config.train.rollouts, run_config.train.devices)
    mode = "resume" if resume else ("force" if force else "new")
    with contextlib.ExitStack() as stack:
        stack.enter_context(signals.handled())
        with _checks.as_input_error():
            if resume:
                stack.enter_context(run_dir.open(mode))
                # the lock is ours: read the stored config again
                run_config = _resumed_config(run_dir, problem, overrides)
            elif mode == "new" and run_dir is not None:
                run_dir.check_new()  # at once; open() checks again, holding the lock
            # everything that can refuse the run, before a new run's directory exists
            run_config, built, trainer = _prepare(
                run_config, built, run_dir, resume, progress, callback
            )
            if run_dir is not None:
                if not resume:
                    stack.enter_context(run_dir.open(mode))
                run_config.save(run_dir.config)
                if resume:
                    _mark_resumed(run_dir, run_config.train.iterations)
        try:
            result = trainer.fit(resume=resume)
        except OSError as error:
            if run_dir is not None:
                _mark_io_error(run_dir, error)
            raise
        # the checkpoint the session started from: not one set aside as damaged on the way
        done_before = trainer.resumed_from
        if run_dir is None:
            return result
        evaluation = None
        if result.status == "completed" and signals.stop_requested():
            # a signal in the last iteration or its checkpoint: asked to stop, not evaluated
            result.status = "interrupted"
            result.message = (
                f"trained all {result.iterations} iterations, then {signals.signal_name()}: not "
                f"evaluated; finish with: stso plot {run_dir.path}"
            )
        try:
            finished = _finished_before(run_dir, result, done_before)
            if finished is not None:
                result.message += " (trained, evaluated and drawn already: nothing to do)"
            if result.status == "completed" and evaluate_after:
                evaluation = _evaluate_trained(
                    run_dir, built, run_config, result, progress, stored=finished
                )
            elif result.state is not None:  # e.g. stopped while compiling: nothing new trained
                evaluation = _stored_evaluation(run_dir, result.iterations)
            result.summary = run_summary(run_dir, built, run_config, result, evaluation)
            run_dir.write_summary(result.summary)
            if plot and evaluation is not None and result.status == "completed" and not finished:
                if progress:
                    print(f"{built.name}: drawing the figures", file=sys.stderr, flush=True)
                try:
                    _draw(run_dir, built, run_config, evaluation, result.summary)
                except Exception as error:  # most often a plot hook of one's own
                    error.add_note(
                        f"raised while drawing the figures: the run is trained and evaluated "
                        f"and its summary written; after a fix, stso plot {run_dir.path} draws "
                        "them"
                    )
                    raise
        except KeyboardInterrupt:
            if result.status == "completed":
                result.message = (
                    f"trained all {result.iterations} iterations, then {signals.signal_name()} "
                    "during the held-out evaluation or the figures; finish both with: stso plot "
                    f"{run_dir.path}"
                )
            result.status = "interrupted"
            result.summary = run_summary(run_dir, built, run_config, result, evaluation)
            run_dir.write_summary(result.summary)
        return result


def _prepare(run_config: RunConfig, built, run_dir, resume: bool, progress, callback):
    """``(run_config with the fingerprint, built problem, Trainer)``; ``ValueError`` for
    anything that rules the run out (a build that fails, a resumed run whose problem changed,
    too little memory, rollouts that do not split over the devices). A new run takes the
    fingerprint of the problem built now (a ``--config`` file's stored one is another run's)."""
    if built is None:
        built = registry.build_entry(run_config.entry, run_config.problem_config)
        check_problem(built, run_config.problem)
    check_memory(built, run_config.train)  # before anything of that size is allocated
    stamp = fingerprint(built, run_config.problem_source)
    if resume:
        summary = readable_summary(run_dir)  # the run's last session's, read once
        _check_not_diverged(run_dir, summary)
        warn_other_devices(summary, run_config.train)
    else:
        stamp["trained_with"] = trained_with(run_config)
        # the held-out evaluation checks the trained design so: a first design its own
        # actuation refuses (an init_params out of its check_params' range) fails now, not then
        first = built.init_design(keys.init_key(run_config.train.seed))
        built.check_design(jax.device_get(first))
    if resume and run_config.fingerprint is not None:
        trained = bool(iterations_done(run_dir))
        stamp = check_fingerprint(run_config, stamp, "resume", built, trained=trained)
    elif run_config.problem is None or (
        "source_sha256" in stamp
        and stamp["source_sha256"] == registry.loaded_digest(run_config.problem_source)
    ):
        # a Problem object (no config to rebuild it from), or a problem built from the file as
        # it is: what a later session compares the problem it is given or builds with
        stamp["behaviour"] = probe(built)
    run_config = dataclasses.replace(run_config, fingerprint=stamp)
    trainer = Trainer(
        built, run_config.train, run_dir=run_dir, progress=progress, callback=callback
    )
    return run_config, built, trainer


def _check_not_diverged(run_dir: RunDirectory, summary: dict) -> None:
    """``ValueError`` for a resume of a run whose training the guard stopped (``non_finite``
    before the iterations its ``config.json`` still plans were done): its config diverges
    there, and each retry would add an update and rotate its last good checkpoint away. A run
    trained to the end whose held-out evaluation was not finite may go on."""
    done = summary.get("iterations")
    if summary.get("status") == "non_finite" and isinstance(done, int):
        planned = RunConfig.load(run_dir.config).train.iterations  # not yet this session's
        if done < planned:
            raise ValueError(
                f"{run_dir.path} stopped non_finite after {done} iterations (summary.json: "
                f"{summary.get('message', '')}); resuming it would diverge again: train its "
                "config as a new run with what that points to changed (stso train --config "
                "DIR/config.json --set FIELD=... --out NEW; lower learning rates where the "
                "updates diverged), from its last good design if you load it in Python"
            )


def _mark_resumed(run_dir: RunDirectory, iterations: int) -> None:
    """Say in ``summary.json`` that a session is on its way: should it be killed, the summary
    does not go on calling an earlier session's design ``completed``."""
    summary = readable_summary(run_dir)
    if not summary:
        return
    run_dir.write_summary(
        {
            **summary,
            "status": "interrupted",
            "message": (
                f"resumed toward {iterations} iterations, and stopped before that session "
                f"wrote its summary (killed?); continue with: stso train --resume {run_dir.path}"
            ),
        }
    )


def _mark_io_error(run_dir: RunDirectory, error: OSError) -> None:
    """Say in an existing ``summary.json`` (a resumed run's, which :func:`_mark_resumed` left
    saying the session may have been killed) that an I/O error stopped training, if the disk
    still takes that; the error itself goes on to the caller (exit status 74)."""
    summary = readable_summary(run_dir)
    if not summary:
        return
    done = iterations_done(run_dir)
    at = f"after checkpoint {done}" if done else "before its first checkpoint"
    reason = " ".join(str(error.strerror or error).split())
    try:
        run_dir.write_summary(
            {
                **summary,
                "status": "interrupted",
                "message": (
                    f"stopped by an I/O error {at} ({reason}); once that is fixed, continue "
                    f"with: stso train --resume {run_dir.path}"
                ),
            }
        )
    except OSError:
        pass  # the disk takes nothing: the message on stderr is all there is


def _run_config(problem, config, problem_config, run_dir, resume, overrides):
    """``(run_config, built problem or None)`` before the run directory is opened."""
    if resume and (config is not None or problem_config is not None):
        raise ValueError("a resumed run uses its own config.json; pass overrides only")
    if isinstance(problem, Problem):
        check_problem(problem, "problem")
        if problem_config is not None:
            raise ValueError("problem_config needs a problem name, reference or factory")
        # a Problem object has only the training's fields: train.NAME is NAME
        bare = {k.removeprefix("train."): v for k, v in overrides.items()}
        paths = [configs.resolve_path(TrainConfig, k.removeprefix("train.")) for k in overrides]
        twice = sorted({p for p in paths if p is not None and paths.count(p) > 1})
        if twice:
            raise ValueError(f"{twice[0]} is given twice (as {', '.join(overrides)})")
        overrides = bare
        unknown = [k for k in overrides if configs.resolve_path(TrainConfig, k) is None]
        if unknown:
            near = configs.did_you_mean(unknown[0], configs.field_paths(TrainConfig))
            raise ValueError(
                f"unknown field {unknown[0]!r}{near}: a Problem object has no problem config "
                "to override, only the training's (TrainConfig) fields; build the Problem "
                "with the value you want, or train from a factory reference "
                '("file.py:build") whose config has that field'
            )
        if resume:
            return _resumed_config(run_dir, problem, overrides), problem
        train_config = configs.with_overrides(config or TrainConfig(), overrides)
        return RunConfig(None, None, train_config), problem
    if resume:
        return _resumed_config(run_dir, problem, overrides), None
    run_config = RunConfig.default("heat1d" if problem is None else problem)
    if problem_config is not None:
        problem_config = as_config(problem_config, run_config.entry.config_type)
        run_config = dataclasses.replace(run_config, problem_config=problem_config)
    if config is not None:
        run_config = dataclasses.replace(run_config, train=config)
    return run_config.with_overrides(overrides), None


def _resumed_config(run_dir: RunDirectory, problem, overrides: dict) -> RunConfig:
    if not run_dir.config.is_file():
        raise ValueError(f"cannot resume: {run_dir.config} does not exist")
    stored = RunConfig.load(run_dir.config)
    if isinstance(problem, Problem):
        if stored.problem is not None:
            raise ValueError(
                f"{run_dir.path} is a run of problem {stored.problem!r}: resume it by that name "
                "(or its reference), not with a Problem object"
            )
    elif problem is not None and stored.problem is not None:
        if problem != stored.problem and registry.resolve(problem).name != stored.problem:
            raise ValueError(
                f"problem must be {stored.problem!r} to resume this run, got {problem!r}"
            )
    elif stored.problem is None:
        raise ValueError(
            f"{run_dir.path} is a run of a Problem object: resume it from Python with the same "
            "object (stso_jax.train(problem, out=..., resume=True))"
        )
    return resumed_config(stored, overrides, run_dir)


def _evaluate_trained(run_dir, problem, run_config, result, progress, stored=None) -> Evaluation:
    """The final design on held-out noise, saved as ``evaluation.npz`` (``stored``: that
    evaluation, already there); a non-finite result turns the run's status to ``non_finite``."""
    evaluation = stored or _evaluate_design(
        run_dir, problem, run_config.train, result.design, result.iterations, progress
    )
    if not evaluation.finite:
        result.status = "non_finite"
        result.message += not_finite_evaluation(evaluation)
    else:
        warn_about_design(problem, evaluation, stacklevel=4)  # train's caller
    return evaluation


def _evaluate_design(run_dir, problem, train, design, iteration: int, progress=False):
    """The held-out evaluation of the run's design after ``iteration`` iterations (evaluation
    stream 0 of its seed), saved as ``evaluation.npz`` with that iteration. On the run's
    devices where this process has them, else on every device (an evaluation does not depend
    on the device count: ``stso plot`` of a run trained on more cores than this machine's)."""
    devices = train.devices if train.devices and train.devices <= jax.device_count() else None
    evaluation = evaluate(
        problem,
        design,
        rollouts=train.eval_rollouts,
        seed=train.seed,
        devices=rollout_device_count(train.eval_rollouts, devices),
        progress=progress,
    )
    evaluation = dataclasses.replace(evaluation, iteration=iteration)
    evaluation.save(run_dir.evaluation)
    return evaluation


def _finished_before(run_dir: RunDirectory, result, done_before) -> Evaluation | None:
    """The stored evaluation of a run a resume found trained, evaluated and drawn to its
    planned end (a retrying wrapper's resume of a done run), else None. Its evaluation and
    figures are those this session would make again (a resume changes neither the design nor
    the evaluation's settings), so they are kept."""
    if done_before is None or result.status != "completed" or result.iterations != done_before:
        return None
    evaluation = _stored_evaluation(run_dir, result.iterations)
    if evaluation is None or not run_dir.figures_of(result.iterations):
        return None
    return evaluation


def _stored_evaluation(run_dir: RunDirectory, iteration: int) -> Evaluation | None:
    """``evaluation.npz`` if it evaluated the design of training iteration ``iteration``
    (the run's latest), else None: one of an earlier design (a resumed run trained on) is
    not the run's evaluation any more, nor is a file that records no iteration."""
    if not run_dir.evaluation.exists():
        return None
    try:
        evaluation = Evaluation.load(run_dir.evaluation)
    except ValueError as error:
        warnings.warn(f"{error}; evaluating the run again", stacklevel=3)
        return None
    return evaluation if evaluation.iteration == iteration else None


# -- evaluate, plot, load --------------------------------------------------------------------


def load_run(path, *, problem: Problem | None = None, checkpoint="latest") -> Run:
    """Read the run directory ``path``: config, built problem, the state of ``checkpoint``
    (``"latest"``, ``"best"`` or a step), history and summary. ``problem``: the Problem object
    a run of one was trained with."""
    return read_run(path, problem=problem, checkpoint=checkpoint, what="load")


def read_run(path, *, problem=None, checkpoint="latest", what: str = "load") -> Run:
    """:func:`load_run` for a purpose ``what``: ``"load"`` warns of a problem that differs from
    the one the run was trained on (an edited file or config.json), ``"compare"`` (scoring the
    design again) refuses it as ``stso eval`` does."""
    run_dir = RunDirectory(path)
    with _checks.as_input_error():
        run_config, built = _open_problem(run_dir, problem, what)
    return _load(run_dir, run_config, built, checkpoint)


def _load(run_dir, run_config, problem, checkpoint) -> Run:
    state, step, _ = _restore(run_dir, run_config, problem, checkpoint)
    history = run_dir.read_metrics() if run_dir.metrics.exists() else {}
    return Run(run_dir.path, run_config, problem, state, step, history, readable_summary(run_dir))


def evaluate_run(
    path,
    *,
    problem: Problem | None = None,
    rollouts: int | None = None,
    eval_seed: int | None = None,
    checkpoint="latest",
    overwrite: bool = False,
    progress: bool = False,
    baseline: str | None = None,
) -> dict:
    """``stso eval``: evaluate a run's design on evaluation stream ``eval_seed`` (default 0,
    ``stso eval --seed``) of the run's seed, as :func:`stso_jax.evaluate` names the two.

    Writes ``eval-seed{eval_seed}[-best|-stepK][-rR].json`` and ``.npz`` beside the training's
    results (which stay as they are); refuses to replace such a file unless ``overwrite``.
    Returns the summary. Raises :class:`NonFiniteResult` if the evaluation is not finite
    (nothing is written then). Uses every device of this process (``stso eval`` exposes those
    the run's training had, so that evaluation stream 0 gives the numbers of its
    ``summary.json``; another device count changes the sums' float32 rounding only).

    ``baseline="lqr"`` (a linear-quadratic problem: heat1d, heat2d, eb1d, cdr1d, heat3d at
    n <= 12) adds the design's gaps to the exact LQ optima
    (:func:`stso_jax.baselines.lq_gaps`) under ``"lqr"``: the objective ``J + P/2`` over the
    LQR's at the same actuators (``policy_gap``) and over the LQ co-design optimum
    (``design_gap``), and the LQ-optimal positions, on the same noise.
    """
    run_dir = RunDirectory(path)
    with contextlib.ExitStack() as stack:
        stack.enter_context(signals.handled())
        with _checks.as_input_error():
            if rollouts is not None:
                _checks.positive_int("rollouts", rollouts)
            seed = 0 if eval_seed is None else eval_seed
            _checks.eval_seed("eval_seed", seed)
            if baseline is not None:
                _checks.one_of("baseline", baseline, BASELINES)
            stack.enter_context(run_dir.open("update"))
            run_config, built = _open_problem(run_dir, problem)
            json_path, npz_path = run_dir.evaluation_paths(seed, checkpoint, rollouts)
            state, step, _ = _restore(run_dir, run_config, built, checkpoint)
            if json_path.exists() and not overwrite:
                raise ValueError(
                    f"{json_path} exists{_of_step(json_path, step)}; pass --overwrite "
                    "(overwrite=True) to replace it"
                )
            # a problem that is not linear-quadratic is refused here, before any rollout
            model = _lq_model(built) if baseline == "lqr" else None
        train = run_config.train
        n = train.eval_rollouts if rollouts is None else rollouts
        evaluation = evaluate(
            built, state.design, rollouts=n, seed=train.seed, eval_seed=seed, progress=progress
        )
        evaluation = dataclasses.replace(evaluation, iteration=int(state.iteration))
        if not evaluation.finite:
            why = divergence_clause(
                evaluation.controlled.state_cost,
                evaluation.uncontrolled.state_cost,
                f"the {n} rollouts",
            )
            raise NonFiniteResult(
                f"the held-out evaluation of checkpoint {step} is not finite (state cost "
                f"{evaluation.summary()['state_cost_controlled_mean']})"
                + (why or ": the design diverges on this noise")
            )
        warn_about_design(built, evaluation, stacklevel=3)  # evaluate_run's caller
        summary = {
            "problem": built.name,
            "checkpoint": step,
            "iterations": int(state.iteration),
            "estimator": train.estimator,
            "seed": train.seed,
            **evaluation_summary(built, run_config, evaluation, seed),
        }
        if model is not None:
            if progress:
                print(f"{built.name}: the exact LQ optima (Riccati, LQ co-design)", file=sys.stderr)
            with _checks.as_input_error():  # e.g. rollouts that are not the LQ model's system
                summary["lqr"] = _lqr_gaps(built, state.design, model, train.seed, seed, evaluation)
        with signals.critical():  # both files or neither: a signal waits for the pair
            evaluation.save(npz_path)
            write_json(json_path, summary)
        summary["path"] = str(json_path)
        return summary


def _lq_model(problem):
    try:
        return lq_model(problem)
    except TooLarge as error:  # too large to build (or check): its own message
        raise ValueError(f"baseline 'lqr': {error}") from None
    except ValueError as error:
        raise ValueError(
            "baseline 'lqr' needs a linear-quadratic problem (an affine, time-invariant step, "
            f"a quadratic tracking cost and linear actuation, as {LQ_PROBLEMS} have): {error}"
        ) from None


def _of_step(path: pathlib.Path, step: int) -> str:
    """``" (of checkpoint K; the run's is now N)"`` when the evaluation at ``path`` is of
    another checkpoint than ``step`` (a run resumed since), else ""."""
    try:
        stored = load_json_object(path, "evaluation").get("checkpoint")
    except ValueError:
        return ""
    if stored is None or stored == step:
        return ""
    return f" (of checkpoint {stored}; this evaluation would be of checkpoint {step})"


def _lqr_gaps(problem, design, model, seed: int, eval_seed: int, evaluation) -> dict:
    return lq_gaps(
        problem,
        design,
        key=keys.evaluation_key(seed, eval_seed),
        rollouts=evaluation.n_rollouts,
        trained=evaluation.controlled.objective,
        model=model,
    )


def plot_run(path, *, problem: Problem | None = None) -> list[pathlib.Path]:
    """``stso plot``: draw every figure of the run directory ``path`` into ``path/figures``;
    returns the files written. A run whose ``evaluation.npz`` is missing or of an earlier
    design (a run trained with ``--no-eval``, stopped, or resumed and stopped) has its latest
    design evaluated first, as ``stso train`` would have, and the evaluation added to its
    ``summary.json`` (marked ``completed`` if the run was trained to the end); a run whose
    session wrote no summary of its latest checkpoint (stopped at once, killed) gets one."""
    run_dir = RunDirectory(path)
    with contextlib.ExitStack() as stack:
        stack.enter_context(signals.handled())
        with _checks.as_input_error():
            stack.enter_context(run_dir.open("update"))
            run_config, built = _open_problem(run_dir, problem, "plot")
            state, step, history = _restore(run_dir, run_config, built, "latest")
            _check_summary_is_not_lost(run_dir, run_config, step)
        evaluation = _stored_evaluation(run_dir, step)
        if evaluation is None:
            evaluation = _evaluate_design(run_dir, built, run_config.train, state.design, step)
        summary = readable_summary(run_dir)
        session = session_of(run_dir, run_config, step, history)
        if summary.get("iterations") == step:  # a summary of this design gets its evaluation
            updated = {**summary, **evaluation_summary(built, run_config, evaluation, 0)}
            if summary.get("status") == "interrupted" and session.status == "completed":
                # trained to the end, stopped during its evaluation: finished now
                updated.update(status=session.status, message=session.message)
        else:
            # none (a run stopped at once by a second signal, or killed) or one of an earlier
            # session: the summary of the latest checkpoint, as its session would have written
            updated = run_summary(run_dir, built, run_config, session, evaluation)
        if updated.get("status") == "completed" and not evaluation.finite:
            updated.update(
                status="non_finite", message=updated["message"] + not_finite_evaluation(evaluation)
            )
        if updated != summary:
            run_dir.write_summary(updated)
        return _draw(run_dir, built, run_config, evaluation, updated)


def _check_summary_is_not_lost(run_dir: RunDirectory, run_config, step: int) -> None:
    """``ValueError`` if the summary is of a later checkpoint than the newest intact one
    (``step``): that checkpoint was set aside as damaged or removed, and a summary of the
    older design would replace the record of the run's result. A resume trains the lost
    iterations again (the same noise, so the same design) and then evaluates and draws."""
    summarised = readable_summary(run_dir).get("iterations")
    if isinstance(summarised, bool) or not isinstance(summarised, int) or summarised <= step:
        return
    resume = (
        f"stso train --resume {run_dir.path}"
        if run_config.problem is not None
        else f"stso_jax.train(problem, out={str(run_dir.path)!r}, resume=True)"
    )
    raise ValueError(
        f"{run_dir.summary} is of checkpoint {summarised}, which is gone (set aside as "
        f"damaged, or removed); the newest intact checkpoint is {step}. Drawing it would "
        f"replace the run's summary with an older design's: {resume} trains on from {step} "
        "to the same result, then evaluates and draws it"
    )


def _draw(run_dir, problem, run_config, evaluation, summary) -> list[pathlib.Path]:
    try:
        history = run_dir.read_metrics()
    except ValueError as error:  # a missing or damaged metrics.csv: draw what needs no history
        warnings.warn(f"{error}; drawing no history figures", stacklevel=2)
        history = {}
    entry = None if run_config.problem is None else run_config.entry
    written = draw_run_figures(
        problem,
        evaluation,
        history,
        summary,
        run_dir.figures,
        extra=None if entry is None else entry.plot,
    )
    run_dir.record_figures(written, evaluation.iteration)  # what --force may delete
    return written


def _open_problem(run_dir: RunDirectory, problem: Problem | None, what: str = "evaluate"):
    if not run_dir.config.is_file():
        raise ValueError(run_dir.not_a_run())
    run_config = RunConfig.load(run_dir.config)
    if problem is not None:
        check_problem(problem, "problem")
        if run_config.problem is not None:
            raise ValueError(
                f"{run_dir.path} is a run of {run_config.problem!r}; it is rebuilt from that, "
                "leave problem out"
            )
        built = problem
    else:
        built = registry.build_entry(run_config.entry, run_config.problem_config)
        check_problem(built, run_config.problem)
    check_fingerprint(run_config, fingerprint(built, run_config.problem_source), what, built)
    return run_config, built


def _restore(run_dir, run_config, problem, checkpoint):
    """``(state, step, history)`` of ``checkpoint``: ``"latest"`` (the newest intact),
    ``"best"`` or a step."""
    config = dataclasses.replace(run_config.train, devices=None)
    # the state's structure does not depend on the devices; this process may have fewer
    init_fn, _ = make_train(problem, config)
    # a process that does not hold the run's lock (load_run; the run may be training) only reads
    read_only = not run_dir.held
    with Checkpoints(
        run_dir.checkpoints, keep=config.keep_checkpoints, read_only=read_only
    ) as ckpt:
        steps = ckpt.all_steps()
        if not steps:
            raise ValueError(f"{run_dir.path} holds no checkpoint")
        if checkpoint == "latest":
            step = None
        elif checkpoint == "best":
            step = "best"
        elif isinstance(checkpoint, str) and not checkpoint.isdigit():
            raise ValueError(
                f"checkpoint must be latest, best or one of {steps}, got {checkpoint!r}"
            )
        else:
            step = _checks.positive_int("checkpoint", checkpoint, minimum=0)
            if step not in steps:
                raise ValueError(f"checkpoint must be latest, best or one of {steps}, got {step}")
        state, history = ckpt.restore(init_fn(), step)
    return state, int(state.iteration), history
