"""Figures of the state field of a 1D problem, from a held-out evaluation (a periodic axis
drawn up to ``x = L``, where the node at 0 is repeated)."""

from __future__ import annotations

import typing

import numpy as np

from stso_jax.plotting import style

if typing.TYPE_CHECKING:  # for annotations only: the figures draw from arrays
    from stso_jax.evaluation import Evaluation


def space_time(problem, evaluation: Evaluation, path, *, sample: int = 0, channel: int = 0):
    """Contours of one random rollout, uncontrolled and controlled on the same noise, with the
    actuator positions and the desired regions (1D problems)."""
    style.check_drawable("space_time", problem, evaluation, 1, channel=channel, sample=sample)
    grid, t = problem.grid, evaluation.times
    (x,) = style.closed_axes(grid)  # a periodic axis drawn up to x = L, the node at 0 again
    fields = [
        np.stack([style.closed(grid, row) for row in system.samples[sample, :, channel]])
        for system in (evaluation.uncontrolled, evaluation.controlled)
    ]
    limit = max(np.max(np.abs(f)) for f in fields)
    figure = style.new_figure(10.0, 4.2)
    axes = figure.subplots(1, 2, sharey=True)
    for ax, field, title in zip(axes, fields, ("uncontrolled", "controlled (same noise)")):
        mesh = ax.pcolormesh(
            x, t, field, shading="nearest", cmap="RdBu_r", vmin=-limit, vmax=limit, rasterized=True
        )
        for low, high, _ in style.desired_regions(problem, channel):
            # a band along the top says which side of the edges is desired
            ax.axvspan(low, high, ymin=0.97, color=style.TARGET, lw=0)
            for edge in (low, high):
                if 0.0 < edge < grid.lengths[0]:  # not on the frame, nor a periodic seam
                    ax.axvline(edge, color=style.TARGET, lw=1.4, ls="-.")
        if grid.periodic[0]:  # the ring once: node 0's cell is half at 0, half at L
            ax.set_xlim(0.0, grid.lengths[0])
        ax.set_xlabel(style.X_LABEL)
        ax.set_title(title)
    stacks = style.stacked(evaluation.position[:, 0])
    for i, (position, _) in enumerate(stacks):
        axes[1].axvline(
            position, color="black", lw=1.6, ls="--", label="actuators" if i == 0 else None
        )
    style.label_stacks(axes[1], stacks, t[-1], fontsize="small", fontweight="bold")
    if style.desired_regions(problem, channel):
        axes[1].plot(
            [], [], color=style.TARGET, lw=1.4, ls="-.", label="desired regions (top band)"
        )
    axes[1].legend(loc="upper right", bbox_to_anchor=(1.0, 0.96), framealpha=0.9, fontsize="small")
    axes[0].set_ylabel(style.T_LABEL)
    colorbar = figure.colorbar(mesh, ax=axes, shrink=0.9)
    colorbar.set_label(style.state_label(problem.spde, channel))
    figure.suptitle(f"{problem.name}: one held-out rollout (sample {sample})")
    return style.save(figure, path)


def final_snapshot(problem, evaluation: Evaluation, path, *, channel: int = 0):
    """Mean ±2σ of the state at the final time over the held-out rollouts, controlled and
    uncontrolled, with the desired regions shaded (1D problems)."""
    style.check_drawable("final_snapshot", problem, evaluation, 1, channel=channel)
    grid = problem.grid
    (x,) = style.closed_axes(grid)
    figure = style.new_figure(7.5, 4.2)
    ax = figure.subplots()
    for i, (low, high, target) in enumerate(style.desired_regions(problem, channel)):
        ax.axvspan(low, high, color=style.REGION, label="desired region" if i == 0 else None)
        ax.hlines(target, low, high, color=style.TARGET, lw=2, label="target" if i == 0 else None)
    for system, color, label in (
        (evaluation.uncontrolled, style.UNCONTROLLED, "uncontrolled"),
        (evaluation.controlled, style.CONTROLLED, "controlled"),
    ):
        mean = style.closed(grid, system.state_mean[-1, channel])
        std = style.closed(grid, system.state_std[-1, channel])
        ax.fill_between(x, mean - 2 * std, mean + 2 * std, color=color, alpha=0.25, lw=0)
        ax.plot(x, mean, color=color, lw=2, label=f"{label} mean ± 2σ")
    stacks = style.stacked(evaluation.position[:, 0])
    bottom = ax.get_ylim()[0]
    ax.plot(
        [x for x, _ in stacks],
        np.full(len(stacks), bottom),
        "^",
        color="black",
        ms=9,
        clip_on=False,
        label="actuators",
    )
    style.label_stacks(ax, stacks, bottom, fontsize="small", fontweight="bold")
    ax.set_xlabel(style.X_LABEL)
    ax.set_ylabel(f"{style.state_label(problem.spde, channel)} at t = T")
    ax.set_xlim(0.0, problem.grid.lengths[0])
    ax.set_title(
        f"{problem.name}: final time T = {evaluation.times[-1]:g}, "
        f"{evaluation.n_rollouts} held-out rollouts"
    )
    ax.legend(loc="best", fontsize="small", framealpha=0.9)
    return style.save(figure, path)
