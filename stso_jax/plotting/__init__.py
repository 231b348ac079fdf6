"""Figures of a run (``stso plot DIR``), drawn on Matplotlib's Agg canvas into ``DIR/figures``.

* ``spacetime.png`` — one held-out rollout, uncontrolled and controlled on the same noise, as
  space-time contours with the actuator positions (1D problems);
* ``final_snapshot.png`` — mean ±2σ of the final state over the held-out rollouts, controlled
  and uncontrolled, desired regions shaded (1D problems);
* ``convergence.png`` — loss, state cost and effective sample size per iteration;
* ``actuators.png`` — actuator positions over the iterations;
* whatever the problem's own ``plot`` hook draws (:class:`~stso_jax.problems.ProblemEntry`):
  the 2D problems' contours, shapes and animation are in :mod:`stso_jax.plotting.fields_2d`.
"""

from __future__ import annotations

import pathlib

from stso_jax.plotting.fields import final_snapshot, space_time
from stso_jax.plotting.history import actuator_positions, convergence
from stso_jax.plotting.style import new_figure

__all__ = [
    "actuator_positions",
    "convergence",
    "final_snapshot",
    "new_figure",
    "plot_run",
    "space_time",
]


def plot_run(path, *, problem=None, evaluation=None, run_config=None) -> list[pathlib.Path]:
    """Draw every figure of the run directory ``path``; returns the files written.

    ``problem``, ``evaluation`` and ``run_config`` default to what the directory holds; a run
    without ``evaluation.npz`` is evaluated first (``stso eval`` defaults).
    """
    from stso_jax import problems
    from stso_jax.config import RunConfig
    from stso_jax.evaluation import Evaluation
    from stso_jax.training.run import evaluate_run
    from stso_jax.training.run_dir import RunDirectory

    run_dir = RunDirectory(path)
    if run_config is None:
        if not run_dir.config.exists():
            raise ValueError(f"{run_dir.path} is not a run directory (no {run_dir.config.name})")
        run_config = RunConfig.load(run_dir.config)
    entry = problems.get(run_config.problem)
    if problem is None:
        problem = entry.build(run_config.problem_config)
    if evaluation is None:
        if not run_dir.evaluation.exists():
            evaluate_run(run_dir.path)
        evaluation = Evaluation.load(run_dir.evaluation)
    history = run_dir.read_metrics()
    figures = run_dir.figures
    figures.mkdir(parents=True, exist_ok=True)

    written = []
    if problem.grid.ndim == 1:
        from stso_jax.plotting.style import cost_channels

        channel = cost_channels(problem)[0]
        written.append(space_time(problem, evaluation, figures / "spacetime.png", channel=channel))
        written.append(
            final_snapshot(problem, evaluation, figures / "final_snapshot.png", channel=channel)
        )
    if history["iteration"]:
        written.append(
            convergence(problem, history, figures / "convergence.png", run_dir.read_summary())
        )
        written.append(actuator_positions(problem, history, figures / "actuators.png"))
    if entry.plot is not None:
        written.extend(pathlib.Path(p) for p in entry.plot(problem, evaluation, figures))
    return written
