"""A hand-written velocity feedback on eb1d's beam, as a check on where damping is cheap.

``u_i = -g <m_i, v>`` (collocated velocity feedback through each actuator's footprint), on the
noise-free default beam (mode 3, exact propagator, dt = 0.01), for two placements: packed in
the initial box, and spread over mode 3's antinodes. Prints the state cost relative to the
uncontrolled one and the control energy ``P / 2``.

    .venv/bin/python studies/eb_feedback.py
"""

from __future__ import annotations

import numpy as np
from common import build

PLACEMENTS = {"initial box": (0.42, 0.47, 0.53, 0.58), "antinodes": (1 / 6, 0.45, 0.55, 5 / 6)}
GAINS = (30.0, 100.0, 200.0)


def cost(problem, positions, gain):
    spde, grid = problem.spde, problem.grid
    n, dx, dt = grid.shape[0], grid.dx, problem.dt
    propagator = spde.propagator()
    width = problem.actuation.width
    m = np.exp(-((grid.x[None] - np.asarray(positions)[:, None]) ** 2) / (2 * width**2))
    weight = np.asarray(problem.cost.weight)[0]
    x = np.asarray(spde.initial_state(None), dtype=np.float64).reshape(-1)
    state_cost = energy = 0.0
    for _ in range(problem.n_steps):
        u = -gain * (m @ x[n:]) * dx
        force = u @ m
        x = propagator @ (x + np.concatenate([np.zeros(n), dt * force]))
        state_cost += np.sum(weight * x[:n] ** 2) * dx * dt
        energy += np.sum(force**2) * dx * dt
    return state_cost, energy


def main():
    problem = build("eb1d")
    uncontrolled, _ = cost(problem, PLACEMENTS["initial box"], 0.0)
    print(f"uncontrolled, noise-free: J = {uncontrolled:.4g}")
    for label, positions in PLACEMENTS.items():
        for gain in GAINS:
            j, p = cost(problem, positions, gain)
            print(f"{label:12s} g = {gain:5.0f}: ratio {j / uncontrolled:.3f}, P/2 = {p / 2:.4g}")


if __name__ == "__main__":
    main()
