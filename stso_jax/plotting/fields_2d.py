"""Figures of the 2D problems, drawn by ``stso plot``.

* every 2D problem whose state is a field on the grid and that has no figure of its own (a
  problem of one's own) — ``field_snapshots.png``: one held-out rollout at the initial,
  middle and final time and the mean final field, uncontrolled and controlled;

and through the registry ``plot`` hooks of the library's 2D problems:

* heat2d — ``heat2d_contours.png``: one held-out rollout at the initial, middle and final
  time, uncontrolled and controlled on the same noise, with the desired regions outlined and
  the actuators in magenta (the paper's Fig. heat2d);
* softlimb2d — ``softlimb_shapes.png``: the limb's mean final shape over the held-out rollouts,
  controlled and uncontrolled, with the rest shape, the target tip and the actuators (on the
  particles they sit on; a number counts co-located actuators); ``softlimb_rollout.gif``: one
  held-out rollout, both systems on the same noise, animated.

Everything is drawn on Agg figures from :func:`stso_jax.plotting.new_figure` (no pyplot).
"""

from __future__ import annotations

import pathlib
import typing

import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter

from stso_jax._files import atomic_path
from stso_jax.plotting.style import (
    CONTROLLED,
    TARGET,
    UNCONTROLLED,
    cell_outline,
    check_drawable,
    draw_outline,
    frame_domain,
    new_figure,
    save,
    state_label,
    target_values,
    to_walls,
    weighted_nodes,
)

if typing.TYPE_CHECKING:  # for annotations only: the figures draw from arrays
    from stso_jax.evaluation import Evaluation

ACTUATOR = "magenta"


def _mark_actuators(ax, points: np.ndarray, **style) -> None:
    """Actuators at ``points`` ``(N, 2)``: magenta dots edged in black."""
    ax.scatter(*np.asarray(points).T, color=ACTUATOR, edgecolor="black", **style)


# -- heat2d ---------------------------------------------------------------------------------


def heat2d_figures(problem, evaluation: Evaluation, figures_dir) -> list[pathlib.Path]:
    """The heat2d plot hook."""
    return [heat2d_contours(problem, evaluation, pathlib.Path(figures_dir) / "heat2d_contours.png")]


def heat2d_contours(problem, evaluation: Evaluation, path, *, sample: int = 0) -> pathlib.Path:
    """Temperature of held-out rollout ``sample`` at ``t = 0, T/2, T``, both systems."""
    return field_snapshots(
        problem,
        evaluation,
        path,
        sample=sample,
        mean=False,
        label="temperature h",
        title=f"{problem.name}: one held-out rollout (targets 1.0 on the four outer regions, "
        "0.5 in the centre, outlined in green; actuators in magenta)",
    )


def field_snapshots(
    problem,
    evaluation: Evaluation,
    path,
    *,
    sample: int = 0,
    channel: int = 0,
    mean: bool = True,
    label: str | None = None,
    title: str | None = None,
) -> pathlib.Path:
    """The state field of held-out rollout ``sample`` at ``t = 0, T/2, T``, uncontrolled (top)
    and controlled (bottom) on the same noise, and with ``mean`` the mean final field over
    all held-out rollouts; the nodes the cost weights outlined in green, the actuators in
    magenta (2D problems whose state is a field on the grid; ``stso plot`` draws it as
    ``field_snapshots.png`` for those without a figure of their own)."""
    check_drawable("field_snapshots", problem, evaluation, 2, channel=channel, sample=sample)
    grid = problem.grid
    times = evaluation.times
    frames = [0, len(times) // 2, len(times) - 1]
    systems = (
        ("uncontrolled", evaluation.uncontrolled),
        ("controlled", evaluation.controlled),
    )
    panels = []  # per row: (title, field) per column
    for name, system in systems:
        field = system.samples[sample, :, channel]
        row = [(f"{name}, t = {times[f]:.3g}", field[f]) for f in frames]
        if mean:
            row.append(
                (
                    f"{name}, mean of {evaluation.n_rollouts}, t = {times[-1]:.3g}",
                    system.state_mean[-1, channel],
                )
            )
        panels.append(row)
    values = np.stack([field for row in panels for _, field in row])
    # the colour bar spans the target too, so that it can be read off
    values = np.append(values.ravel(), target_values(problem, channel))
    low, high = float(np.min(values)), float(np.max(values))
    if low < 0.0 < high:  # a diverging map centred on 0
        limit = max(-low, high)
        low, high, cmap = -limit, limit, "RdBu_r"
    else:
        cmap = "viridis"
    levels = np.linspace(low, high, 25) if high > low else np.linspace(low - 1, low + 1, 3)
    mask = weighted_nodes(problem, channel)
    outline = None if mask is None else cell_outline(grid, mask)
    columns = len(panels[0])
    # rows as high as the domain's shape wants (a 2:1 plate: half a square's)
    aspect = min(grid.lengths[1] / grid.lengths[0], 2.0)
    figure = new_figure(4.0 * columns, 2 * (3.2 * aspect + 0.8) + 0.8)
    axes = figure.subplots(2, columns, sharex=True, sharey=True, squeeze=False)
    for r, row in enumerate(panels):
        for c, (heading, field) in enumerate(row):
            ax = axes[r, c]
            (x, y), filled_field = to_walls(grid, field)
            filled = ax.contourf(x, y, filled_field.T, levels=levels, cmap=cmap)
            if mask is not None:
                draw_outline(ax, outline)
            if r == 1:
                _mark_actuators(ax, evaluation.position, s=70, zorder=3)
            ax.set_title(heading)
            ax.set_aspect("equal")
            frame_domain(ax, grid)
    for ax in axes[1]:
        ax.set_xlabel("x")
    for ax in axes[:, 0]:
        ax.set_ylabel("y")
    colorbar = figure.colorbar(filled, ax=axes, shrink=0.85)
    colorbar.set_label(label or state_label(problem.spde, channel))
    where = ", the cost's region outlined in green" if mask is not None else ""
    walls = ", walls drawn thick" if not all(grid.periodic) else ""
    figure.suptitle(
        title
        or f"{problem.name}: one held-out rollout, both systems{where}, actuators in magenta{walls}"
    )
    return save(figure, path)


# -- softlimb2d -----------------------------------------------------------------------------


def softlimb_figures(problem, evaluation: Evaluation, figures_dir) -> list[pathlib.Path]:
    """The softlimb2d plot hook."""
    figures_dir = pathlib.Path(figures_dir)
    return [
        softlimb_shapes(problem, evaluation, figures_dir / "softlimb_shapes.png"),
        softlimb_animation(problem, evaluation, figures_dir / "softlimb_rollout.gif"),
    ]


def _positions(limb, state: np.ndarray) -> np.ndarray:
    """All particle positions ``(nx + 1, ny, 2)`` of a state ``(4, nx, ny)`` (NumPy)."""
    free = limb.rest[1:] + np.moveaxis(np.asarray(state[:2]), 0, -1)
    return np.concatenate([limb.rest[:1], free], axis=0)


def _draw_lattice(ax, positions: np.ndarray, color, label=None, **style) -> None:
    for j in range(positions.shape[1]):
        ax.plot(*positions[:, j].T, color=color, label=label if j == 0 else None, **style)
    for i in range(positions.shape[0]):
        ax.plot(*positions[i].T, color=color, **style)


def _actuator_particles(limb, position: np.ndarray) -> dict[tuple[int, int], int]:
    """``(i, j)`` lattice index (root column 0) of each actuator -> how many sit there."""
    index = np.rint((position - limb.grid.lower) / limb.spacing).astype(int)
    counts: dict[tuple[int, int], int] = {}
    for i, j in index:
        counts[(int(i) + 1, int(j))] = counts.get((int(i) + 1, int(j)), 0) + 1
    return counts


def _tip_target(problem) -> np.ndarray:
    """Target tip positions: rest tip column plus the cost's target displacement."""
    limb = problem.spde
    target = np.asarray(problem.cost.target)
    return limb.rest[-1] + np.stack([target[0, -1], target[1, -1]], axis=-1)


def softlimb_shapes(problem, evaluation: Evaluation, path) -> pathlib.Path:
    """Mean final shapes, controlled and uncontrolled, with actuators and the target."""
    limb = problem.spde
    controlled = _positions(limb, evaluation.controlled.state_mean[-1])
    uncontrolled = _positions(limb, evaluation.uncontrolled.state_mean[-1])
    figure = new_figure(9.0, 4.6)
    ax = figure.subplots()
    _draw_lattice(ax, limb.rest, "0.75", "rest (initial)", lw=1, ls="--")
    _draw_lattice(ax, uncontrolled, UNCONTROLLED, "uncontrolled, mean at T", lw=1.8)
    _draw_lattice(ax, controlled, CONTROLLED, "controlled, mean at T", lw=1.8)
    target = _tip_target(problem)
    ax.scatter(
        *target.T, marker="*", s=160, color=TARGET, edgecolor="black", zorder=4, label="target tip"
    )
    ax.plot([0, 0], [limb.rest[0, 0, 1] - 0.5, limb.rest[0, -1, 1] + 0.5], color="black", lw=4)
    for n, ((i, j), count) in enumerate(_actuator_particles(limb, evaluation.position).items()):
        size, label = 90 + 40 * (count - 1), "actuators" if n == 0 else None
        _mark_actuators(ax, controlled[i, j][None], s=size, zorder=5, label=label)
        if count > 1:
            ax.annotate(str(count), controlled[i, j], xytext=(6, 6), textcoords="offset points")
    tip_c = controlled[-1].mean(axis=0) - limb.rest[-1].mean(axis=0)
    tip_u = uncontrolled[-1].mean(axis=0) - limb.rest[-1].mean(axis=0)
    ax.set_title(
        f"{problem.name}: mean final shapes over {evaluation.n_rollouts} held-out rollouts\n"
        f"mean tip displacement (x, y): controlled ({tip_c[0]:+.3f}, {tip_c[1]:+.3f}), "
        f"uncontrolled ({tip_u[0]:+.3f}, {tip_u[1]:+.3f})",
        fontsize="medium",
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x [particle spacing l]")
    ax.set_ylabel("y [l]")
    ax.legend(loc="lower left", fontsize="small", ncol=3, framealpha=0.9)
    return save(figure, path)


def softlimb_animation(
    problem, evaluation: Evaluation, path, *, sample: int = 0, max_frames: int = 60
) -> pathlib.Path:
    """One held-out rollout, uncontrolled and controlled on the same noise, as a GIF of at most
    ``max_frames`` frames."""
    limb = problem.spde
    states = {
        "uncontrolled": evaluation.uncontrolled.samples[sample],
        "controlled": evaluation.controlled.samples[sample],
    }
    stride = max(1, -(-len(evaluation.times) // max_frames))
    frames = list(range(0, len(evaluation.times), stride))
    everything = np.concatenate(
        [_positions(limb, s[f]).reshape(-1, 2) for s in states.values() for f in frames]
    )
    low, high = everything.min(axis=0) - 0.5, everything.max(axis=0) + 0.5
    figure = new_figure(9.0, 4.2)
    ax = figure.subplots()
    target = _tip_target(problem)
    actuators = list(_actuator_particles(limb, evaluation.position))

    def draw(frame):
        ax.clear()
        _draw_lattice(ax, limb.rest, "0.8", "rest", lw=1, ls="--")
        for (label, series), color in zip(states.items(), (UNCONTROLLED, CONTROLLED)):
            positions = _positions(limb, series[frame])
            _draw_lattice(ax, positions, color, label, lw=1.8)
            if label == "controlled":
                points = np.array([positions[i, j] for i, j in actuators])
                _mark_actuators(ax, points, s=60, zorder=5)
        ax.scatter(*target.T, marker="*", s=140, color=TARGET, edgecolor="black", zorder=4)
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(low[1], high[1])
        ax.set_aspect("equal")
        ax.set_title(
            f"{problem.name}: held-out rollout {sample}, t = {evaluation.times[frame]:.3f}"
        )
        ax.legend(loc="lower left", fontsize="small", ncol=3)

    animation = FuncAnimation(figure, draw, frames=frames)
    path = pathlib.Path(path)
    with atomic_path(path) as temporary:  # the temporary name ends in .gif, as Pillow needs
        animation.save(temporary, writer=PillowWriter(fps=12), dpi=72)  # ~0.5 MB
    return path
