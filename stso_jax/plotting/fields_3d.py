"""Figures of the state field of a 3D problem, from a held-out evaluation."""

from __future__ import annotations

import typing

import numpy as np

from stso_jax.plotting import style

if typing.TYPE_CHECKING:  # for annotations only: the figures draw from arrays
    from stso_jax.evaluation import Evaluation

PLANES = ((0, 1), (0, 2), (1, 2))  # the axes each slice shows: x-y, x-z, y-z
NAMES = "xyz"


def final_slices(problem, evaluation: Evaluation, path, *, channel: int = 0):
    """The mean final state over the held-out rollouts, uncontrolled (top) and controlled
    (bottom), on the three axis-aligned planes through the node where the controlled mean is
    largest in magnitude among the nodes the cost weights (all nodes if it weights every one
    or none), those nodes outlined, the actuators projected onto each plane (3D problems).
    A periodic axis is drawn up to ``L``."""
    style.check_drawable("final_slices", problem, evaluation, 3, channel=channel)
    grid = problem.grid
    coordinates = style.closed_axes(grid)
    controlled = evaluation.controlled.state_mean[-1, channel]
    fields = tuple(
        style.closed(grid, f) for f in (evaluation.uncontrolled.state_mean[-1, channel], controlled)
    )
    mask = style.weighted_nodes(problem, channel)
    magnitude = np.abs(controlled) if mask is None else np.where(mask, np.abs(controlled), -1.0)
    centre = np.unravel_index(np.argmax(magnitude), controlled.shape)
    targets = np.abs(style.target_values(problem, channel))
    limit = max([float(np.max(np.abs(f))) for f in fields] + targets.tolist()) or 1.0
    figure = style.new_figure(12.0, 7.5)
    axes = figure.subplots(2, 3)
    for row, (field, label) in enumerate(zip(fields, ("uncontrolled", "controlled"))):
        for column, (a, b) in enumerate(PLANES):
            normal = 3 - a - b
            section = np.take(field, centre[normal], axis=normal)
            ax = axes[row, column]
            mesh = ax.pcolormesh(
                coordinates[a],
                coordinates[b],
                section.T,
                shading="nearest",
                cmap="RdBu_r",
                vmin=-limit,
                vmax=limit,
                rasterized=True,
            )
            if mask is not None:  # the weighted nodes on this plane, if it has any
                cut = np.take(mask, centre[normal], axis=normal)
                style.draw_outline(ax, style.cell_outline(grid, cut, (a, b)), halo=False)
            ax.plot(
                evaluation.position[:, a],
                evaluation.position[:, b],
                "^",
                color="black",
                ms=7,
                clip_on=False,  # an actuator on the frame (x = 0) drawn whole
                label="actuators (projected)" if row == column == 0 else None,
            )
            ax.set_xlim(0.0, grid.lengths[a])
            ax.set_ylim(0.0, grid.lengths[b])
            ax.set_aspect("equal")
            ax.set_xlabel(NAMES[a])
            ax.set_ylabel(NAMES[b])
            value = coordinates[normal][centre[normal]]
            ax.set_title(f"{label}, {NAMES[normal]} = {value:.3g}")
    axes[0, 0].legend(loc="upper right", fontsize="small", framealpha=0.9)
    colorbar = figure.colorbar(mesh, ax=axes, shrink=0.9)
    colorbar.set_label(f"mean {style.state_label(problem.spde, channel)} at t = T")
    figure.suptitle(
        f"{problem.name}: final time T = {evaluation.times[-1]:g}, mean of "
        f"{evaluation.n_rollouts} held-out rollouts"
    )
    return style.save(figure, path)
