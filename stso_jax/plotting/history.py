"""Figures of a run's metrics history (``metrics.csv``)."""

from __future__ import annotations

import numpy as np

from stso_jax.plotting import style


def convergence(problem, history: dict, path, evaluation_summary: dict | None = None):
    """Loss, state cost (mean ±1σ over the training rollouts) and effective sample size per
    iteration; held-out results as reference lines when ``evaluation_summary`` is given."""
    it = np.asarray(history["iteration"])
    window = max(1, len(it) // 50)
    figure = style.new_figure(7.5, 8.0)
    ax_loss, ax_cost, ax_ess = figure.subplots(3, 1, sharex=True)

    _per_iteration(ax_loss, it, np.asarray(history["loss"]), "tab:purple", window)
    ax_loss.set_ylabel("loss (estimator objective) [-]")
    ax_loss.legend(fontsize="small")

    mean, std = np.asarray(history["state_cost_mean"]), np.asarray(history["state_cost_std"])
    # where the spread exceeds the mean the band's lower edge would be <= 0 on the log axis:
    # it stops at a tenth of the least mean, so one such iteration does not flatten the rest
    positive = mean[mean > 0]
    floor = 0.1 * float(np.min(positive)) if positive.size else 1e-12
    ax_cost.fill_between(
        it,
        np.maximum(mean - std, floor),
        mean + std,
        color=style.CONTROLLED,
        alpha=0.2,
        lw=0,
        label="training rollouts ± 1σ",
    )
    ax_cost.plot(it, mean, color=style.CONTROLLED, lw=1.0, label="training mean")
    if "validation_state_cost_mean" in history:
        val = np.asarray(history["validation_state_cost_mean"])
        keep = np.isfinite(val)
        ax_cost.plot(it[keep], val[keep], "o-", color="tab:orange", ms=3, label="validation mean")
    if evaluation_summary:
        for key, color, label in (
            ("state_cost_uncontrolled_mean", style.UNCONTROLLED, "held-out uncontrolled"),
            ("state_cost_controlled_mean", "black", "held-out controlled (final design)"),
        ):
            ax_cost.axhline(evaluation_summary[key], color=color, ls="--", lw=1.2, label=label)
    ax_cost.set_yscale("log")
    style.plain_log_ticks(ax_cost)
    ax_cost.set_ylabel("state cost J [-], log scale")
    ax_cost.legend(fontsize="small", ncols=2)

    ess = np.asarray(history["ess"])
    _per_iteration(ax_ess, it, ess, "tab:red", window, legend=False)
    of = f" of {evaluation_summary['rollouts']}" if "rollouts" in (evaluation_summary or {}) else ""
    ax_ess.set_ylabel(f"effective sample size [rollouts{of}]")
    ax_ess.set_xlabel("iteration")
    ax_ess.set_ylim(0.0, max(2.0, 1.1 * float(np.max(ess))))
    if (evaluation_summary or {}).get("estimator") == "direct":
        ax_ess.set_title(
            "the path-integral weights' effective sample size: a diagnostic only (the direct "
            "estimator uses no weights)",
            fontsize="small",
        )
    figure.suptitle(f"{problem.name}: convergence")
    return style.save(figure, path)


def _per_iteration(ax, it, values, color, window: int, *, legend: bool = True) -> None:
    """``values`` per iteration, faint, under their moving average over ``window``; alone where
    ``window`` is 1 (under 100 iterations), which the average would hide."""
    averaged = f"moving average over {window} iterations"
    raw, averaged = ("per iteration", averaged) if legend else (None, None)
    if window == 1:
        ax.plot(it, values, color=color, lw=1.2, label=raw)
        return
    ax.plot(it, values, color=color, lw=0.6, alpha=0.4, label=raw)
    ax.plot(it, style.moving_average(values, window), color=color, lw=1.8, label=averaged)


def actuator_positions(problem, history: dict, path, *, channel: int = 0, final=None):
    """Actuator positions over the iterations: lines against iteration in 1D (desired regions
    shaded), paths in the domain in 2D (in 3D their projection on the x-y plane) over the
    outline of the nodes the cost weights on ``channel`` (projected too). A move across the
    seam of a periodic axis breaks the line instead of crossing the domain. ``final``:
    ``(iteration, positions (N, ndim))`` of the trained design, the end of each path when it is
    the design after the history's last update (``metrics.csv`` has the design each update
    started from)."""
    it = np.asarray(history["iteration"])
    n = problem.actuation.n_actuators
    if final is not None and len(it) and final[0] == it[-1] + 1:
        it, history = _with_final(history, problem.grid.ndim, *final)
    figure = style.new_figure(7.5, 4.2 if problem.grid.ndim == 1 else 6.0)
    ax = figure.subplots()
    colors = [style.ACTUATOR_COLORS[i % len(style.ACTUATOR_COLORS)] for i in range(n)]
    if problem.grid.ndim == 1:
        for k, (low, high, _) in enumerate(style.desired_regions(problem, channel)):
            ax.axhspan(low, high, color=style.REGION, label="desired region" if k == 0 else None)
        for i in range(n):
            iters, xs = _seamless(problem.grid, [0], it, history[f"position_{i}"])
            ax.plot(iters, xs, color=colors[i], lw=1.5, label=f"actuator {i}")
        ax.set_xlabel("iteration")
        ax.set_ylabel(style.X_LABEL)
        ax.set_ylim(0.0, problem.grid.lengths[0])
    else:
        mask = style.weighted_nodes(problem, channel)
        if mask is not None:
            projected = mask if mask.ndim == 2 else mask.any(axis=2)
            style.draw_outline(ax, style.cell_outline(problem.grid, projected))
            ax.plot([], [], color=style.TARGET, lw=1.5, label="cost's region")
        for i in range(n):
            xs, ys = history[f"position_{i}_x"], history[f"position_{i}_y"]
            ax.plot(
                *_seamless(problem.grid, [0, 1], xs, ys),
                color=colors[i],
                lw=1.2,
                label=f"actuator {i}",
                clip_on=False,  # a path along the frame (x = 0) drawn whole
            )
            ax.plot(xs[-1], ys[-1], "s", color=colors[i], zorder=3, clip_on=False)
            # the start over the end: an actuator that moved little shows both
            ax.plot(
                xs[0],
                ys[0],
                "o",
                color=colors[i],
                mfc="none",
                ms=9,
                mew=1.5,
                zorder=4,
                clip_on=False,
            )
        style.frame_domain(ax, problem.grid)
        ax.set_aspect("equal")
        ax.set_xlabel(style.X_LABEL)
        ax.set_ylabel("position y [length unit]")
    ax.legend(fontsize="small", loc="best", ncols=2)
    title = f"{problem.name}: actuator positions during training"
    if problem.grid.ndim > 1:
        title += " (○ start, ■ end)"
    if problem.grid.ndim == 3:  # z is not drawn: say so
        title += "\nprojected on the x-y plane; z in metrics.csv (position_i_z)"
    ax.set_title(title)
    return style.save(figure, path)


def _with_final(history: dict, ndim: int, iteration: int, positions) -> tuple[np.ndarray, dict]:
    """The iterations and position columns of ``history`` with the trained design's appended."""
    positions = np.asarray(positions, dtype=float).reshape(-1, ndim)
    extended = dict(history)
    for i, position in enumerate(positions):
        names = [f"position_{i}"] if ndim == 1 else [f"position_{i}_{a}" for a in "xyz"[:ndim]]
        for name, value in zip(names, position):
            extended[name] = np.append(np.asarray(history[name], dtype=float), value)
    return np.append(np.asarray(history["iteration"]), iteration), extended


def _seamless(grid, axes: list[int], *columns) -> list[np.ndarray]:
    """``columns`` (equal lengths) with a NaN row inserted wherever a column of a position
    on a periodic axis (``axes[k]`` for the k-th of the last ``len(axes)`` columns) jumps by
    more than half the axis: the actuator crossed the seam, not the domain."""
    columns = [np.asarray(c, dtype=float) for c in columns]
    positions = columns[len(columns) - len(axes) :]
    jump = np.zeros(max(len(columns[0]) - 1, 0), dtype=bool)
    for axis, values in zip(axes, positions):
        if grid.periodic[axis]:
            jump |= np.abs(np.diff(values)) > grid.lengths[axis] / 2
    cuts = np.flatnonzero(jump) + 1
    return [np.insert(c, cuts, np.nan) for c in columns]


def compare_convergence(histories: list[tuple[str, dict]], path, *, held_out=None):
    """The training state cost of several runs over their iterations, one curve (moving
    average) per ``(label, history)``; ``held_out``: each run's held-out controlled state cost
    (or None), drawn as a dashed line in its colour."""
    figure = style.new_figure(7.5, 4.5)
    ax = figure.subplots()
    held_out = held_out or [None] * len(histories)
    for index, ((label, history), level) in enumerate(zip(histories, held_out)):
        color = f"C{index % 10}"
        it = np.asarray(history["iteration"])
        mean = np.asarray(history["state_cost_mean"])
        window = max(1, len(it) // 50)
        ax.plot(it, style.moving_average(mean, window), color=color, lw=1.5, label=label)
        if level is not None:
            ax.axhline(level, color=color, ls="--", lw=1.0)
    ax.set_yscale("log")
    style.plain_log_ticks(ax)
    ax.set_xlabel("iteration")
    ax.set_ylabel("training state cost J, moving average [-], log scale")
    ax.legend(fontsize="small", title="dashed: held-out, final design")
    return style.save(figure, path)
