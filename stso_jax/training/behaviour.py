"""What a problem does, in a few numbers: how a run notices that the problem file it was
trained on now builds another problem.

A run of a problem file of one's own records :func:`behaviour` when it starts. When the file's
digest has changed, a later session builds the problem again, runs the same probe and compares
(:func:`behaviour_change`): an edit of the dynamics, noise, initial state, actuators, their
gain, the cost or the policy's output moves some of the numbers; an edit of a comment or of the
script around the factory moves none.

The probe is short on purpose, so that a chaotic system (whose long rollouts amplify float
round-off) gives the same numbers on another CPU: a few steps from the initial state, then
single steps at later times (a quarter, half and three quarters of the horizon, and its last
step) from the states those steps reached and from a state three times as far from the initial
one (so that an edit acting only at later times, or only on larger states, moves a number
too). The policy is also probed with its initial weights moved at random (:data:`MOVE`), so
that a policy starting at zero output whatever it reads (zero gains) still shows what it
reads. An edit acting only where none of this looks (a term switched on by a state the probe
does not reach) is not seen.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

import stso_jax
from stso_jax._files import finite_json
from stso_jax.coloured_noise import noise_model
from stso_jax.problem import Problem

PROBE_STEPS = 5
MOVE = 0.1  # the standard deviation of the probe's move of every policy weight
RELATIVE_TOLERANCE = 1e-4  # float32 round-off of a few steps, summed in another order

#: what each number is, for messages
NUMBERS = {
    "initial_energy": "the initial state's energy",
    "force_energy": "the actuators' force energy at their gain",
    "state_cost": f"the state cost of {PROBE_STEPS} probe steps",
    "final_energy": f"the state's energy after {PROBE_STEPS} probe steps",
    "policy_output": "the initial policy's output",
    "later_step_energy": "the state's energy one step on at later times",
    "later_state_cost": "the state cost at later times",
    "later_policy_output": "the initial policy's output at later times",
    "far_step_energy": "the energy one step on from a farther state",
    "far_state_cost": "the state cost of a farther state",
    "far_policy_output": "the initial policy's output at a farther state",
    "moved_policy_output": "the output of a policy with moved weights at the probe's states",
    "far_moved_policy_output": "the output of a policy with moved weights at a farther state",
}

#: the probe's later times, fractions of the horizon (the last step stands for 1)
LATER = (0.0, 0.25, 0.5, 0.75, 1.0)


def behaviour(problem: Problem) -> dict:
    """The probe of ``problem``: its initial design (of ``jax.random.key(0)``), the initial
    state of ``key(1)``, :data:`PROBE_STEPS` steps of its SPDE under the force of every
    actuator at full gain (``u = gain``) and the noise of ``key(2)``, and from the state they
    reach and, apart, one three times as far from the initial state, one step at each of the
    :data:`LATER` times (noise of ``key(3)``) with the cost and the policy's output there.

    Returns ``{name: float or None}`` (:data:`NUMBERS`; None where not finite, as config.json
    stores it) and ``"library"``, the stso_jax version that ran it (a step of another version
    may legitimately differ).
    """
    spde, actuation, cost = problem.spde, problem.actuation, problem.cost
    dt, dV, rho = problem.dt, problem.grid.dV, problem.rho
    noise = noise_model(spde, spde.noise_shape, modal=False)

    def probe(design):
        x0 = spde.initial_state(jax.random.key(1))
        gain = jnp.full((actuation.n_actuators,), actuation.gain, x0.dtype)
        force = actuation.force(actuation.prepare(design["actuators"]), gain, x0)

        def step(carry, n):
            x, state_cost = carry
            dw = noise.increment(jax.random.key(2), n, dt, dV, x0.dtype)
            x = spde.step(x, n * dt, dt * force + noise.kick(dw) / math.sqrt(rho))
            return (x, state_cost + cost.running((n + 1) * dt, x) * dt), None

        steps = jnp.arange(min(PROBE_STEPS, problem.n_steps))
        (x, state_cost), _ = jax.lax.scan(step, (x0, jnp.zeros((), x0.dtype)), steps)
        state_cost = state_cost + cost.terminal(x)
        controls = problem.controls(design["policy"], x0, jnp.zeros((), x0.dtype))
        numbers = {
            "initial_energy": jnp.sum(x0**2) * dV,
            "force_energy": jnp.sum(force**2) * dV,
            "state_cost": state_cost,
            "final_energy": jnp.sum(x**2) * dV,
            "policy_output": jnp.sum(controls**2),
        }
        # the farther state is an extrapolation the dynamics may never reach (a negative
        # concentration): its numbers are kept apart, so that a NaN there hides nothing else
        for prefix, state in (("later", x), ("far", x0 + 3.0 * (x - x0))):
            energy = cost_there = output = jnp.zeros((), x0.dtype)
            for fraction in LATER:
                n = min(round(fraction * problem.n_steps), problem.n_steps - 1)
                t = jnp.asarray(n * dt, x0.dtype)
                dw = noise.increment(jax.random.key(3), n, dt, dV, x0.dtype)
                moved = spde.step(state, t, dt * force + noise.kick(dw) / math.sqrt(rho))
                energy = energy + jnp.sum(moved**2) * dV
                cost_there = cost_there + cost.running(t, state)
                output = output + jnp.sum(problem.controls(design["policy"], state, t) ** 2)
            numbers[f"{prefix}_step_energy"] = energy
            numbers[f"{prefix}_state_cost"] = cost_there + cost.terminal(state)
            numbers[f"{prefix}_policy_output"] = output
        moved = _moved(design["policy"], jax.random.key(4))

        def moved_output(state, fraction):
            t = jnp.asarray(fraction * problem.horizon, x0.dtype)
            return jnp.sum(problem.controls(moved, state, t) ** 2)

        # the farther state apart, as above: a NaN there hides nothing else
        numbers["moved_policy_output"] = moved_output(x0, 0.0) + moved_output(x, 0.5)
        numbers["far_moved_policy_output"] = moved_output(x0 + 3.0 * (x - x0), 0.0)
        return numbers

    numbers = jax.jit(probe)(problem.init_design(jax.random.key(0)))
    stamp = {name: float(value) for name, value in jax.device_get(numbers).items()}
    return {**finite_json(stamp), "library": stso_jax.__version__}


def _moved(params, key: jax.Array):
    """``params`` with every float weight moved by ``MOVE`` times a standard normal."""
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(key, max(len(leaves), 1))
    moved = [
        leaf + MOVE * jax.random.normal(k, leaf.shape, leaf.dtype)
        if jnp.issubdtype(leaf.dtype, jnp.floating)
        else leaf
        for leaf, k in zip(leaves, keys)
    ]
    return jax.tree.unflatten(tree, moved)


def behaviour_change(then: dict, now: dict) -> tuple[str, bool]:
    """``(what moved, sure)``: the numbers of two probes that differ beyond
    :data:`RELATIVE_TOLERANCE`, as ``"label: a then, b now; ..."`` ("" if none), and whether
    the verdict can be trusted. Not when the probes come from two versions of the library; a
    number finite in both that moved is a sure change; otherwise a number finite in one probe
    only (an overflow in one, which says little about the rest) leaves the verdict unsure. A
    number not finite in both agrees; numbers only one probe has (one of another version) are
    left out."""
    changed, moved_finite, half_finite = [], False, False
    for name, label in NUMBERS.items():
        if name not in then or name not in now:
            continue
        a, b = then[name], now[name]
        if a is None and b is None:
            continue
        if a is None or b is None:
            half_finite = True
        elif math.isclose(a, b, rel_tol=RELATIVE_TOLERANCE, abs_tol=1e-30):
            continue
        else:
            moved_finite = True
        changed.append(f"{label}: {_number(a)} then, {_number(b)} now")
    same_library = then.get("library") == now.get("library")
    return "; ".join(changed), same_library and (moved_finite or not half_finite)


def _number(value: float | None) -> str:
    return "not finite" if value is None else f"{value:.6g}"
