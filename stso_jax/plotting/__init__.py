"""Figures of a run, drawn on Matplotlib's Agg canvas from data: a problem, its held-out
evaluation, the metrics history and the summary (``stso plot DIR`` reads those from a run
directory and calls :func:`draw_run_figures`; this package reads no files itself).

* ``spacetime.png`` — one held-out rollout, uncontrolled and controlled on the same noise, as
  space-time contours with the actuator positions (1D problems);
* ``final_snapshot.png`` — mean ±2σ of the final state over the held-out rollouts, controlled
  and uncontrolled, desired regions shaded (1D problems);
* ``field_snapshots.png`` — one held-out rollout at three times and the mean final state,
  both systems, desired regions outlined (2D problems whose state is a field on the grid,
  unless the problem draws its own figures);
* ``final_slices.png`` — the mean final state, controlled and uncontrolled, on the three
  axis-aligned planes through its largest value (3D problems);
* ``convergence.png`` — loss, state cost and effective sample size per iteration;
* ``actuators.png`` — actuator positions over the iterations;
* whatever the problem's own ``plot`` hook draws (:class:`~stso_jax.problems.ProblemEntry`):
  the 2D problems' contours, shapes and animation are in :mod:`stso_jax.plotting.fields_2d`.
"""

from __future__ import annotations

import pathlib

from stso_jax.plotting.fields import final_snapshot, space_time
from stso_jax.plotting.fields_2d import field_snapshots, heat2d_figures, softlimb_figures
from stso_jax.plotting.fields_3d import final_slices
from stso_jax.plotting.history import actuator_positions, convergence
from stso_jax.plotting.style import cost_channels, new_figure, save

__all__ = [
    "actuator_positions",
    "convergence",
    "field_snapshots",
    "final_slices",
    "final_snapshot",
    "heat2d_figures",
    "softlimb_figures",
    "draw_run_figures",
    "new_figure",
    "save",
    "space_time",
]


def draw_run_figures(
    problem, evaluation, history: dict, summary: dict, figures_dir, *, extra=None
) -> list[pathlib.Path]:
    """Draw every figure of a run into ``figures_dir``; returns the files written.

    Args:
        problem: the built :class:`~stso_jax.problem.Problem`.
        evaluation: its held-out :class:`~stso_jax.evaluation.Evaluation`.
        history: the metrics history, column -> values ({} draws no history figures).
        summary: the run's summary (held-out reference lines on the convergence plot).
        figures_dir: where to write (created if absent).
        extra: the problem's own ``plot(problem, evaluation, figures_dir)`` hook, or None.
    """
    figures = pathlib.Path(figures_dir)
    figures.mkdir(parents=True, exist_ok=True)
    written = []
    if problem.grid.ndim == 1:
        channel = cost_channels(problem)[0]
        written.append(space_time(problem, evaluation, figures / "spacetime.png", channel=channel))
        written.append(
            final_snapshot(problem, evaluation, figures / "final_snapshot.png", channel=channel)
        )
    if problem.grid.ndim == 2 and extra is None and _a_field(problem):
        channel = cost_channels(problem)[0]
        written.append(
            field_snapshots(problem, evaluation, figures / "field_snapshots.png", channel=channel)
        )
    if problem.grid.ndim == 3:
        channel = cost_channels(problem)[0]
        written.append(
            final_slices(problem, evaluation, figures / "final_slices.png", channel=channel)
        )
    if len(history.get("iteration", [])):
        written.append(convergence(problem, history, figures / "convergence.png", summary))
        written.append(
            actuator_positions(
                problem,
                history,
                figures / "actuators.png",
                channel=cost_channels(problem)[0],
                final=None
                if evaluation.iteration is None
                else (evaluation.iteration, evaluation.position),
            )
        )
    if extra is not None:
        written.extend(pathlib.Path(p) for p in extra(problem, evaluation, figures))
    return written


def _a_field(problem) -> bool:
    """Whether the state is a field on the grid, ``(C, *grid.shape)``."""
    return tuple(problem.spde.state_shape[1:]) == tuple(problem.grid.shape)
