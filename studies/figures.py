"""Paper-style figures of the studies (Matplotlib Agg canvas, written to ``docs/figures/``)."""

from __future__ import annotations

import numpy as np
from common import FIGURES
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

CONTROLLED, UNCONTROLLED, REGION, TARGET = "tab:blue", "tab:gray", "#c7e9c0", "tab:green"
CHANNEL_NAMES = {1: ("h",), 2: ("deflection y", "velocity v")}


def new_figure(width, height):
    figure = Figure(figsize=(width, height), layout="constrained", dpi=110)
    FigureCanvasAgg(figure)
    return figure


def save(figure, name):
    FIGURES.mkdir(parents=True, exist_ok=True)
    path = FIGURES / name
    figure.savefig(path)
    return path


def regions(problem):
    """``(low, high, target)`` runs of weighted nodes of the cost's channel 0."""
    weight = np.broadcast_to(problem.cost.weight, problem.spde.state_shape)[0]
    target = np.broadcast_to(problem.cost.target, problem.spde.state_shape)[0]
    x, half, out, start = problem.grid.x, 0.5 * problem.grid.dx, [], None
    for j in range(len(x) + 1):
        inside = j < len(x) and weight[j] > 0
        if inside and start is None:
            start = j
        if start is not None and (not inside or target[j] != target[start]):
            out.append((x[start] - half, x[j - 1] + half, float(target[start])))
            start = j if inside else None
    return out


def contours(name, problem, controlled, uncontrolled, times, position, sample=0):
    """One held-out rollout, uncontrolled and controlled on the same noise, per channel."""
    x = problem.grid.x
    n_channels = problem.spde.state_shape[0]
    figure = new_figure(10.0, 3.6 * n_channels)
    axes = np.atleast_2d(figure.subplots(n_channels, 2, sharex=True, sharey=True))
    for c in range(n_channels):
        fields = [uncontrolled.states[sample, :, c], controlled.states[sample, :, c]]
        limit = max(np.abs(f).max() for f in fields)
        for ax, field, title in zip(axes[c], fields, ("uncontrolled", "controlled (same noise)")):
            mesh = ax.pcolormesh(
                x,
                times,
                field,
                shading="nearest",
                cmap="RdBu_r",
                vmin=-limit,
                vmax=limit,
                rasterized=True,
            )
            for low, high, _ in regions(problem) if c == 0 else ():
                ax.axvline(low, color="green", lw=1, ls=":")
                ax.axvline(high, color="green", lw=1, ls=":")
            ax.set_title(f"{title}: {CHANNEL_NAMES[n_channels][c]}")
        for p in position:
            axes[c, 1].axvline(p, color="black", lw=1.4, ls="--")
        axes[c, 0].set_ylabel("t")
        figure.colorbar(mesh, ax=axes[c], shrink=0.9).set_label(CHANNEL_NAMES[n_channels][c])
    for ax in axes[-1]:
        ax.set_xlabel("x")
    figure.suptitle(
        f"{name}: held-out rollout {sample} (dashed: actuators, dotted: scored region edges)"
    )
    return save(figure, f"{name}_contours.png")


def final_snapshot(name, problem, controlled, uncontrolled, position):
    """Mean ± 2σ of channel 0 at t = T (left) and of the running state cost over time (right)."""
    x = problem.grid.x
    figure = new_figure(11.0, 4.0)
    ax, ax_cost = figure.subplots(1, 2)
    for i, (low, high, target) in enumerate(regions(problem)):
        ax.axvspan(low, high, color=REGION, label="scored region" if i == 0 else None)
        ax.hlines(target, low, high, color=TARGET, lw=2, label="target" if i == 0 else None)
    for system, color, label in (
        (uncontrolled, UNCONTROLLED, "uncontrolled"),
        (controlled, CONTROLLED, "controlled"),
    ):
        final = system.states[:, -1, 0]
        mean, std = final.mean(0), final.std(0)
        ax.fill_between(x, mean - 2 * std, mean + 2 * std, color=color, alpha=0.25, lw=0)
        ax.plot(x, mean, color=color, lw=2, label=f"{label}, mean ± 2σ")
    low = ax.get_ylim()[0]
    ax.plot(
        position,
        np.full(len(position), low),
        "^",
        color="black",
        ms=9,
        clip_on=False,
        label="actuators",
    )
    ax.set_xlabel("x")
    ax.set_ylabel(f"{CHANNEL_NAMES[problem.spde.state_shape[0]][0]} at t = T")
    ax.set_xlim(0, problem.grid.lengths[0])
    ax.legend(fontsize="small")
    ax.set_title(f"final time, {controlled.states.shape[0]} held-out rollouts")
    weight = np.broadcast_to(problem.cost.weight, problem.spde.state_shape)
    target = np.broadcast_to(problem.cost.target, problem.spde.state_shape)
    steps = controlled.states.shape[1]
    times = np.linspace(0, problem.horizon, steps)
    for system, color, label in (
        (uncontrolled, UNCONTROLLED, "uncontrolled"),
        (controlled, CONTROLLED, "controlled"),
    ):
        rate = np.sum(weight * (system.states - target) ** 2, axis=(2, 3)) * problem.grid.dV
        mean, std = rate.mean(0), rate.std(0)
        ax_cost.fill_between(
            times, np.maximum(mean - 2 * std, 0), mean + 2 * std, color=color, alpha=0.25, lw=0
        )
        ax_cost.plot(times, mean, color=color, lw=2, label=label)
    ax_cost.set_xlabel("t")
    ax_cost.set_ylabel("state cost rate (mean ± 2σ)")
    ax_cost.set_title("running state cost")
    ax_cost.legend(fontsize="small")
    figure.suptitle(name)
    return save(figure, f"{name}_final.png")


def convergence(name, history, uncontrolled_cost):
    """Training state cost per iteration (and its 20-iteration moving average), log scale."""
    cost = np.asarray(history["state_cost_mean"])
    figure = new_figure(6.5, 3.8)
    ax = figure.subplots()
    ax.semilogy(cost, color=CONTROLLED, alpha=0.35, lw=1)
    window = min(20, len(cost))
    smooth = np.convolve(cost, np.ones(window) / window, mode="valid")
    ax.semilogy(
        np.arange(window - 1, len(cost)),
        smooth,
        color=CONTROLLED,
        lw=2,
        label="training batch mean J (20-it. average)",
    )
    ax.axhline(uncontrolled_cost, color=UNCONTROLLED, ls="--", label="uncontrolled (held out)")
    ax.set_xlabel("iteration")
    ax.set_ylabel("state cost J")
    ax.legend(fontsize="small")
    ax.set_title(f"{name}: convergence")
    return save(figure, f"{name}_convergence.png")


def estimator_curves(records, name="estimators_curves.png"):
    """Training state cost per iteration, one panel per problem, one colour per estimator."""
    problems = list(dict.fromkeys(r["problem"] for r in records))
    colours = {
        "pathwise": "tab:blue",
        "likelihood_ratio": "tab:orange",
        "direct": "tab:green",
        "naive": "tab:red",
    }
    figure = new_figure(12.0, 3.4 * ((len(problems) + 1) // 2))
    axes = figure.subplots((len(problems) + 1) // 2, 2).ravel()
    for ax, problem in zip(axes, problems):
        sound = [
            np.asarray(r["state_cost"], float)
            for r in records
            if r["problem"] == problem and r["estimator"] != "naive"
        ]
        ax.set_ylim(0.7 * min(c.min() for c in sound), 3 * max(c.max() for c in sound))
        for r in (r for r in records if r["problem"] == problem):
            cost = np.asarray(r["state_cost"], dtype=float)
            window = min(10, len(cost))
            smooth = np.convolve(cost, np.ones(window) / window, mode="valid")
            label = r["estimator"] if r["seed"] == 0 else None
            ax.semilogy(
                np.arange(window - 1, len(cost)),
                smooth,
                color=colours[r["estimator"]],
                lw=1.6,
                ls="-" if r["seed"] == 0 else "--",
                label=label,
            )
            if r["diverged_at"] is not None:
                ax.axvline(r["diverged_at"], color=colours[r["estimator"]], lw=0.8, ls=":")
        ax.set_title(problem)
        ax.set_xlabel("iteration")
        ax.set_ylabel("batch mean J (10-it. avg)")
        ax.legend(fontsize="small")
    figure.suptitle(
        "estimators: training state cost (solid: seed 0, dashed: seed 1); naive leaves the chart "
        "upwards, dotted line: its first NaN"
    )
    return save(figure, name)


def cost_curves(runs, title, name, order=None):
    """Training state cost per iteration of several variants (``{variant: [records]}``)."""
    figure = new_figure(7.0, 4.0)
    ax = figure.subplots()
    colours = iter(["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"])
    for variant in order or runs:
        colour = next(colours)
        for i, r in enumerate(sorted(runs[variant], key=lambda r: r["seed"])):
            cost = np.asarray(r["state_cost"], dtype=float)
            window = min(10, len(cost))
            smooth = np.convolve(cost, np.ones(window) / window, mode="valid")
            ax.semilogy(
                np.arange(window - 1, len(cost)),
                smooth,
                color=colour,
                lw=1.2,
                alpha=0.8,
                label=variant if i == 0 else None,
            )
    ax.set_xlabel("iteration")
    ax.set_ylabel("batch mean J (10-it. avg)")
    ax.set_title(title)
    ax.legend(fontsize="small")
    return save(figure, name)


def placement_comparison(problem, systems, name="nagumo1d_placement.png"):
    """Paper fig. nagumo_comparison: for each placement ``label -> (controlled, positions)``:
    (a) running state cost over time, (b) mean |u_i| over time per actuator, (c) final state."""
    figure = new_figure(15.0, 4.2)
    ax_cost, ax_u, ax_final = figure.subplots(1, 3)
    weight = np.broadcast_to(problem.cost.weight, problem.spde.state_shape)
    colours = iter(["tab:blue", "tab:orange", "tab:green", "tab:red"])
    x = problem.grid.x
    for label, (traj, positions) in systems.items():
        colour = next(colours)
        rate = np.sum(weight * traj.states**2, axis=(2, 3)) * problem.grid.dV
        times = np.linspace(0, problem.horizon, rate.shape[1])
        low, high = np.quantile(rate, [0.1, 0.9], axis=0)
        ax_cost.fill_between(times, low, high, color=colour, alpha=0.2, lw=0)
        ax_cost.plot(times, rate.mean(0), color=colour, lw=2, label=label)
        u = np.abs(traj.controls).mean(0)  # (K, N)
        t_u = np.arange(u.shape[0]) * problem.dt
        for i in np.argsort(positions):
            ax_u.plot(t_u, u[:, i], color=colour, lw=1.2, label=f"{label} x={positions[i]:.1f}")
        final = traj.states[:, -1, 0]
        ax_final.fill_between(
            x,
            final.mean(0) - 2 * final.std(0),
            final.mean(0) + 2 * final.std(0),
            color=colour,
            alpha=0.2,
            lw=0,
        )
        ax_final.plot(x, final.mean(0), color=colour, lw=2, label=label)
        ax_final.plot(positions, np.full(len(positions), -0.12), "^", color=colour, ms=8)
    for low, high, _ in regions(problem):
        ax_final.axvspan(low, high, color=REGION, zorder=0)
    ax_cost.set(
        xlabel="t", ylabel="state cost rate (mean, 10-90 %)", title="(a) state cost", yscale="log"
    )
    ax_u.set(xlabel="t", ylabel="mean |u_i|", title="(b) control per actuator")
    ax_final.set(xlabel="x", ylabel="h at t = T", title="(c) final time (mean ± 2σ)")
    ax_cost.legend(fontsize="small")
    ax_u.legend(fontsize="x-small", ncol=2)
    ax_final.legend(fontsize="small")
    figure.suptitle("nagumo1d: optimised vs hand placements, policy optimised in each (seed 0)")
    return save(figure, name)
