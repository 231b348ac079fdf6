"""Shared pieces of the figures: Agg figures, axis labels, desired regions from the cost.

Figures are built with :class:`matplotlib.figure.Figure` on the Agg canvas, never through
``pyplot``, so drawing them neither needs a display nor changes the user's backend. Lengths
and times are in the problem's own units (heat1d: the rod length and the diffusion time).
"""

from __future__ import annotations

import pathlib

import numpy as np
from matplotlib import ticker
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from stso_jax._files import atomic_path
from stso_jax.cost import TrackingCost

X_LABEL = "position x [length unit]"
T_LABEL = "time t [time unit]"
CONTROLLED, UNCONTROLLED, TARGET, REGION = "tab:blue", "tab:gray", "tab:green", "#c7e9c0"
#: one colour per actuator, in turn: matplotlib's default cycle without the target's green
#: and the uncontrolled gray, which would read as the cost's region or the other system
ACTUATOR_COLORS = ("C0", "C1", "C3", "C4", "C5", "C6", "C8", "C9")
WALL_WIDTH = 3.0  # points: the spines of a 2D field's walls (its periodic sides stay thin)


def new_figure(width: float = 6.4, height: float = 4.0) -> Figure:
    """An Agg figure (constrained layout) for a problem's own plot hook to draw on."""
    figure = Figure(figsize=(width, height), layout="constrained", dpi=120)
    FigureCanvasAgg(figure)
    return figure


def save(figure: Figure, path, **options) -> pathlib.Path:
    """Write ``figure`` to ``path`` atomically (format from the suffix)."""
    path = pathlib.Path(path)
    with atomic_path(path) as temporary:
        figure.savefig(temporary, format=path.suffix.lstrip(".") or None, **options)
    return path


def state_label(spde, channel: int) -> str:
    """A figure's label for ``channel`` of ``spde``'s state: its ``channel_names`` entry, else
    ``state X(t, x)`` (one channel) or ``state channel c``."""
    if spde.channel_names is not None:
        return spde.channel_names[channel]
    return "state X(t, x)" if spde.n_channels == 1 else f"state channel {channel}"


def cost_channels(problem) -> list[int]:
    """Channels the state cost weighs (channel 0 if the cost says nothing)."""
    cost = problem.cost
    if isinstance(cost, TrackingCost):
        weight = np.broadcast_to(cost.weight, problem.spde.state_shape)
        channels = [c for c in range(weight.shape[0]) if np.any(weight[c] > 0)]
        if channels:
            return channels
    return [0]


def desired_regions(problem, channel: int) -> list[tuple[float, float, float]]:
    """``(low, high, target)`` intervals of a 1D tracking cost on ``channel``: maximal runs of
    weighted nodes with one target, each widened by half a spacing to its cells' extent. On a
    periodic axis, drawn over ``[0, L]``, node 0's cell is ``[0, dx/2]`` and ``[L - dx/2, L]``:
    a region through the seam is two intervals, one ending at ``L``, one starting at 0."""
    cost, grid = problem.cost, problem.grid
    if not isinstance(cost, TrackingCost) or grid.ndim != 1:
        return []
    shape = problem.spde.state_shape
    weight = np.broadcast_to(cost.weight, shape)[channel]
    target = np.broadcast_to(cost.target, shape)[channel]
    x, half = grid.x, 0.5 * grid.dx
    regions, start = [], None
    for j in range(len(x) + 1):
        inside = j < len(x) and weight[j] > 0
        if inside and start is not None and target[j] != target[start]:
            regions.append((x[start] - half, x[j - 1] + half, float(target[start])))
            start = j
        elif inside and start is None:
            start = j
        elif not inside and start is not None:
            regions.append((x[start] - half, x[j - 1] + half, float(target[start])))
            start = None
    if grid.periodic[0] and regions and weight[0] > 0:
        length = grid.lengths[0]
        low, high, value = regions[0]
        regions[0] = (0.0, high, value)
        low, high, last = regions[-1]
        if weight[-1] > 0 and last == value:  # node 0's other half joins the last run
            regions[-1] = (max(low, 0.0), length, value)
        else:
            regions.append((length - half, length, value))
    return regions


def target_values(problem, channel: int) -> np.ndarray:
    """The values a :class:`TrackingCost` asks for on ``channel`` at the nodes it weights
    (empty for another cost): a field figure's colour range takes them in, so that the target
    can be read off its colour bar."""
    cost = problem.cost
    if not isinstance(cost, TrackingCost):
        return np.zeros(0)
    shape = problem.spde.state_shape
    weight = np.broadcast_to(np.asarray(cost.weight), shape)[channel]
    return np.broadcast_to(np.asarray(cost.target), shape)[channel][weight > 0]


def weighted_nodes(problem, channel: int) -> np.ndarray | None:
    """The nodes the cost weights on ``channel`` (a tracking cost's ``weight > 0``, shape
    ``grid.shape``), or None if it has no weights or weights every node or none: what a
    field figure outlines."""
    weight = getattr(problem.cost, "weight", None)
    if weight is None:
        return None
    try:
        weight = np.broadcast_to(np.asarray(weight), problem.spde.state_shape)[channel] > 0
    except ValueError:  # a cost of one's own whose weight is something else
        return None
    return weight if weight.any() and not weight.all() else None


def cell_outline(grid, mask: np.ndarray, axes=(0, 1)) -> list[tuple[tuple, tuple]]:
    """Segments ``((x0, y0), (x1, y1))`` of the boundary of the cells of the nodes in ``mask``
    (boolean, the shape of the grid's ``axes``), each node's cell ``[x - h/2, x + h/2]`` per
    axis: a box of nodes is outlined as a box, closed along a wall (where a contour of the mask
    stopped at its last node and cut its corners). On a periodic axis a cell through the seam
    is drawn at both ends of ``[0, L]``, and no boundary is drawn where a region goes on
    across the seam."""
    mask = np.asarray(mask, bool)
    coordinates = [np.asarray(grid.axes[k], float) for k in axes]
    spacing = [grid.spacing[k] for k in axes]
    periodic = [grid.periodic[k] for k in axes]
    lengths = [grid.lengths[k] for k in axes]
    segments = []
    for normal in (0, 1):  # boundaries across axis `normal`, segments along the other one
        other = 1 - normal
        m = np.moveaxis(mask, normal, 0)
        h = spacing[normal]
        if periodic[normal]:  # between node k - 1 and k, node n - 1 next to node 0
            before, after = np.roll(m, 1, axis=0), m
            places = coordinates[normal] - h / 2
            places[0] = lengths[normal] - h / 2
        else:  # outside the first and the last node: no cell
            outside = np.zeros((1, m.shape[1]), bool)
            before, after = np.concatenate([outside, m]), np.concatenate([m, outside])
            places = np.append(coordinates[normal] - h / 2, coordinates[normal][-1] + h / 2)
        half = spacing[other] / 2
        for k, j in zip(*np.nonzero(before != after)):
            centre = coordinates[other][j]
            ends = [
                (float(places[k]), float(centre - half)),
                (float(places[k]), float(centre + half)),
            ]
            pieces = [ends]
            if periodic[other] and centre - half < 0.0:  # the cell's other half, at L
                pieces.append([(p, q + lengths[other]) for p, q in ends])
            for piece in pieces:
                segments.append(tuple(tuple(point[::-1]) if normal else point for point in piece))
    return segments


def draw_outline(ax, segments, *, halo: bool = True) -> None:
    """:func:`cell_outline`'s segments in the target's green (on a white halo: seen on any
    colour map)."""
    from matplotlib.collections import LineCollection  # only where a figure outlines

    if halo:
        ax.add_collection(LineCollection(segments, colors="white", linewidths=3.5))
    ax.add_collection(LineCollection(segments, colors=TARGET, linewidths=1.5))


def closed_axes(grid) -> list[np.ndarray]:
    """The node coordinates per axis, with ``L`` appended on a periodic axis (whose last node
    is at ``L - dx``), so that a contour plot covers the whole domain."""
    return [
        np.append(axis, length) if periodic else axis
        for axis, length, periodic in zip(grid.axes, grid.lengths, grid.periodic)
    ]


def check_drawable(figure: str, problem, evaluation, ndim: int, *, channel=0, sample=None):
    """``ValueError`` naming what is wrong if ``figure`` (a function drawing ``ndim``-D
    problems) cannot draw ``channel`` (and rollout ``sample`` of the kept ones) of this
    problem's ``evaluation``."""
    if problem.grid.ndim != ndim:
        others = {1: "space_time, final_snapshot", 2: "field_snapshots", 3: "final_slices"}
        raise ValueError(
            f"{figure} draws {ndim}D problems; {problem.name} is {problem.grid.ndim}D "
            f"(its figures: {others[problem.grid.ndim]})"
        )
    channels = evaluation.controlled.state_mean.shape[1]
    if not (isinstance(channel, (int, np.integer)) and 0 <= channel < channels):
        raise ValueError(f"channel must be an integer in [0, {channels - 1}], got {channel!r}")
    if sample is not None:
        kept = evaluation.controlled.samples.shape[0]
        if kept == 0:
            raise ValueError(
                f"{figure} draws a kept rollout, and the evaluation kept none (n_samples=0)"
            )
        if not (isinstance(sample, (int, np.integer)) and 0 <= sample < kept):
            raise ValueError(
                f"sample must be an integer in [0, {kept - 1}] (the rollouts the evaluation "
                f"kept, its n_samples), got {sample!r}"
            )


def frame_domain(ax, grid) -> None:
    """Limits ``[0, L]`` on both axes of a 2D domain (a wall axis's nodes stop short of it),
    its walls drawn as thick spines, periodic sides thin."""
    ax.set_xlim(0.0, grid.lengths[0])
    ax.set_ylim(0.0, grid.lengths[1])
    for periodic, sides in zip(grid.periodic, (("left", "right"), ("bottom", "top"))):
        if not periodic:
            for side in sides:
                ax.spines[side].set_linewidth(WALL_WIDTH)


def closed(grid, field: np.ndarray) -> np.ndarray:
    """``field`` (``grid.shape``) with its first slice repeated at the end of each periodic
    axis: the value at ``x = L`` is the one at ``x = 0``."""
    field = np.asarray(field)
    for axis, periodic in enumerate(grid.periodic):
        if periodic:
            first = np.take(field, [0], axis=axis)
            field = np.concatenate([field, first], axis=axis)
    return field


def to_walls(grid, field: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Coordinates per axis and ``field`` (``grid.shape``) for a contour plot that fills the
    domain: :func:`closed` on a periodic axis, and on a Neumann axis (cell-centred nodes,
    ``dx / 2`` from each wall) the walls added with the value of the node next to each, which
    is the zero-flux condition to first order. A Dirichlet axis is left at its nodes (the wall
    value is the SPDE's)."""
    coordinates = closed_axes(grid)
    field = closed(grid, field)
    for axis, (kind, length) in enumerate(zip(grid.boundaries, grid.lengths)):
        if kind == "neumann":
            coordinates[axis] = np.concatenate([[0.0], coordinates[axis], [length]])
            n = field.shape[axis]
            field = np.take(field, [0, *range(n), n - 1], axis=axis)
    return coordinates, field


def stacked(positions: np.ndarray) -> list[tuple[float, int]]:
    """``[(x, count), ...]`` of 1D actuator positions ``(N,)``, one entry per distinct
    position (snapped actuators on one node draw as one marker; the count says how many)."""
    values, counts = np.unique(np.round(np.asarray(positions, float), 9), return_counts=True)
    return [(float(x), int(k)) for x, k in zip(values, counts)]


def label_stacks(ax, stacks: list[tuple[float, int]], y: float, **text) -> None:
    """``×k`` beside each position that holds ``k > 1`` actuators, at height ``y`` (data)."""
    for x, count in stacks:
        if count > 1:
            ax.annotate(f"×{count}", (x, y), xytext=(4, 2), textcoords="offset points", **text)


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over ``window`` entries (shorter at the start), NaN-free input."""
    values = np.asarray(values, float)
    cumulative = np.concatenate([[0.0], np.cumsum(values)])
    index = np.arange(1, len(values) + 1)
    low = np.maximum(index - window, 0)
    return (cumulative[index] - cumulative[low]) / (index - low)


def plain_log_ticks(ax) -> None:
    """Label a log y-axis (call it once the data is drawn) at 1, 2, 5 x 10^k, or at every
    digit where it spans a decade or less (where 1-2-5 leaves two labels), with plain
    numbers (``200`` rather than ``2 x 10^2``)."""
    low, high = ax.get_ylim()
    narrow = not (0 < low < high) or high / low <= 10.0
    subs = tuple(float(d) for d in range(1, 10)) if narrow else (1.0, 2.0, 5.0)
    ax.yaxis.set_major_locator(ticker.LogLocator(subs=subs))
    ax.yaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(ticker.NullFormatter())
