"""LQ-optimal co-design: the actuator placement that minimises the LQR's exact objective.

For a linear-quadratic problem the best policy at fixed actuators is known in closed form
(:mod:`stso_jax.baselines.lqr`), so the co-design problem reduces to minimising the smooth
function ``V(x, s) = min_policy E[J + P/2]`` of the positions ``x`` (and widths ``s``) of the
Gaussian footprints. Its gradient is that of :func:`~stso_jax.baselines.lq_value` (the
envelope theorem through the Riccati recursion, then autodiff of the footprints). ``V`` is not
convex in the positions (actuators can swap, and a footprint can serve one target region or
another), so it is minimised by Adam
from several starts (the given positions, then uniform draws over the node range), with a
cosine-decayed step so each run settles, the positions projected onto the node range and the
widths onto ``[min_width, inf)`` after every step; the best value over all starts and
iterations is kept. Trained designs live on grid nodes (the grid snap of
:mod:`stso_jax.optim`), so the value at the grid-snapped optimum is reported too.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax

from stso_jax import _checks
from stso_jax.actuation import Params
from stso_jax.baselines.linear_model import LQModel, lq_model
from stso_jax.baselines.lqr import footprints_coincide, lq_value, lqr
from stso_jax.problem import Problem


@dataclasses.dataclass(frozen=True)
class CodesignResult:
    """The LQ co-design optimum (NumPy float64 arrays, JSON-ready via :meth:`summary`).

    Attributes:
        position: best positions, ``(N, ndim)``.
        width: their widths, ``(N,)``.
        value: the LQ optimum ``E[J + P/2]`` there.
        snapped_position: ``position`` moved to the nearest grid nodes.
        snapped_value: the LQ optimum at the snapped positions (same widths).
        node_position: the best layout on nodes found (:func:`node_search` from the snapped
            positions and from the snapped ``initial`` ones, same widths), ``(N, ndim)``.
        node_value: the LQ optimum there (``<= snapped_value``).
        start_values: the best value reached from each start, ``(starts,)``.
        history: the value at every iteration of every start, ``(starts, iterations)``.
    """

    position: np.ndarray
    width: np.ndarray
    value: float
    snapped_position: np.ndarray
    snapped_value: float
    node_position: np.ndarray
    node_value: float
    start_values: np.ndarray
    history: np.ndarray

    def summary(self) -> dict:
        return {
            "position": self.position.tolist(),
            "width": self.width.tolist(),
            "value": self.value,
            "snapped_position": self.snapped_position.tolist(),
            "snapped_value": self.snapped_value,
            "node_position": self.node_position.tolist(),
            "node_value": self.node_value,
            "start_values": self.start_values.tolist(),
        }


def lq_codesign(
    problem: Problem,
    *,
    key: jax.Array,
    initial: Params | None = None,
    starts: int = 4,
    iterations: int = 200,
    learning_rate: float | None = None,
    widths: bool = False,
    min_width: float | None = None,
    model: LQModel | None = None,
) -> CodesignResult:
    """Minimise the LQR value over actuator positions (and widths) from several starts.

    Positions are kept as training keeps them: in the node range on a wall axis, wrapped into
    ``[0, L)`` on a periodic one (where the random starts are drawn too).

    Args:
        problem: a linear-quadratic problem.
        key: draws the random starts.
        initial: ``{"position", "width"}`` of the first start (e.g. a trained design's; moved
            by 1 % of a grid spacing at random if two footprints coincide, where the gradient
            is undefined); None draws all starts. Every start has ``initial``'s widths, else
            the actuation's initial width.
        starts: number of starts (>= 1).
        iterations: Adam steps per start (>= 1).
        learning_rate: peak Adam step in length units (> 0); default 2 % of the shortest side.
        widths: optimise the widths too (the library's default training keeps them fixed).
        min_width: floor on the widths (> 0); default half the smallest grid spacing.
        model: the problem's :func:`~stso_jax.baselines.lq_model`, if already built.
    """
    _checks.positive_int("starts", starts)
    _checks.positive_int("iterations", iterations)
    grid, actuation = problem.grid, problem.actuation
    if learning_rate is None:
        learning_rate = 0.02 * min(grid.lengths)
    _checks.positive("learning_rate", learning_rate)
    if min_width is None:
        min_width = 0.5 * min(grid.spacing)
    _checks.positive("min_width", min_width)
    if initial is not None:
        initial = jax.device_get(initial)
        actuation.check_params(initial)
    model = model if model is not None else lq_model(problem)
    n_act, ndim = actuation.n_actuators, grid.ndim

    with jax.enable_x64(True):
        # the node range on a wall axis; [0, L) on a periodic one, where positions wrap
        periodic = jnp.asarray(grid.periodic)
        lower = jnp.asarray(grid.lower)
        upper = jnp.where(periodic, jnp.asarray(grid.lengths), jnp.asarray(grid.upper))
        draws = jax.random.uniform(key, (starts, n_act, ndim), jnp.float64)
        positions = lower + draws * (upper - lower)
        width0 = (
            jnp.asarray(initial["width"], jnp.float64)
            if initial is not None
            else jnp.full((n_act,), actuation.width, jnp.float64)
        )
        if initial is not None:
            first = jnp.asarray(initial["position"], jnp.float64)
            if footprints_coincide(problem, {"position": first, "width": width0}):
                # coinciding footprints make H singular and the gradient undefined there
                nudge = jax.random.normal(jax.random.fold_in(key, 1), first.shape, jnp.float64)
                first = grid.clip(first + 0.01 * jnp.asarray(grid.spacing) * nudge)
            positions = positions.at[0].set(first)
        options = {
            "iterations": iterations,
            "learning_rate": float(learning_rate),
            "widths": bool(widths),
            "min_width": float(min_width),
        }
        results = [
            _optimise(model, {"position": p, "width": width0}, grid, **options) for p in positions
        ]
        best_values = np.array([float(r[1]) for r in results])
        history = np.stack([np.asarray(r[2]) for r in results])
        if not np.any(np.isfinite(best_values)):
            raise _checks.NumericalError("the LQ value was not finite from any start")
        best = int(np.argmin(np.where(np.isfinite(best_values), best_values, np.inf)))
        best_params = jax.tree.map(np.asarray, results[best][0])
        snapped = {
            "position": np.asarray(grid.snap(jnp.asarray(best_params["position"]))),
            "width": best_params["width"],
        }
    snapped_value = lqr(problem, snapped, model=model).value
    searches = [node_search(problem, snapped, model=model)]
    if initial is not None:
        searches.append(
            node_search(
                problem,
                {"position": np.asarray(initial["position"]), "width": best_params["width"]},
                model=model,
            )
        )
    node_position, node_value = min(searches, key=lambda found: found[1])
    return CodesignResult(
        position=best_params["position"],
        width=best_params["width"],
        value=float(best_values[best]),
        snapped_position=snapped["position"],
        snapped_value=snapped_value,
        node_position=node_position,
        node_value=node_value,
        start_values=best_values,
        history=history,
    )


_lq_value = jax.jit(lq_value)

#: moves of :func:`node_search` at most (each values ``N (3^d - 1)`` layouts): a start far
#: from a local optimum (an untrained design) stops there with the best layout reached
MAX_NODE_MOVES = 32


def node_search(
    problem: Problem,
    actuators: Params,
    *,
    model: LQModel | None = None,
    max_moves: int = MAX_NODE_MOVES,
) -> tuple[np.ndarray, float]:
    """The best layout on grid nodes near ``actuators``, by steepest descent over moves of
    one actuator to a neighbouring node.

    From ``actuators`` moved to their nearest nodes, every move of one actuator by one node
    along any of its axes (the ``3^ndim - 1`` neighbours; across the seam of a periodic axis,
    not past the last node of a wall axis, not onto a node another actuator holds) is valued
    with :func:`~stso_jax.baselines.lq_value`, the one that lowers it most is made, and so on
    until none lowers it, or ``max_moves`` were made. Widths stay as given. The result is no
    worse than the start on nodes, and (unless the moves ran out) a local optimum of such
    moves: no single-actuator step to a neighbouring node improves it.

    Args:
        problem: a linear-quadratic problem.
        actuators: ``{"position" (N, ndim), "width" (N,)}``; positions off nodes start from
            their nearest nodes (so the result may be worse than an off-node layout's value).
        model: the problem's :func:`~stso_jax.baselines.lq_model`, if already built.
        max_moves: moves at most (>= 0).

    Returns:
        ``(positions (N, ndim) float64 on nodes, their LQ value)``.
    """
    actuators = jax.device_get(actuators)
    problem.actuation.check_params(actuators)
    _checks.positive_int("max_moves", max_moves, minimum=0)
    model = model if model is not None else lq_model(problem)
    grid = problem.grid
    lower, spacing = np.asarray(grid.lower), np.asarray(grid.spacing)
    shape, periodic = np.asarray(grid.shape), np.asarray(grid.periodic)
    width = np.asarray(actuators["width"], np.float64)
    with jax.enable_x64(True):
        snapped = np.asarray(grid.snap(jnp.asarray(actuators["position"], jnp.float64)))
    index = np.rint((snapped - lower) / spacing).astype(int)  # (N, ndim)

    def value(index):
        position = lower + index * spacing
        layout = {"position": position, "width": width}
        shared = len({tuple(j) for j in index}) < len(index)  # only then can they coincide
        if shared and footprints_coincide(problem, layout):  # H singular: lqr's pseudo-inverse
            return lqr(problem, layout, model=model).value
        with jax.enable_x64(True):
            return float(_lq_value(model, jax.tree.map(jnp.asarray, layout)))

    moves = [np.array(m) for m in np.ndindex(*(3,) * grid.ndim) if any(v != 1 for v in m)]
    best = value(index)
    for _ in range(max_moves):
        found = None
        for i in range(len(index)):
            others = {tuple(j) for k, j in enumerate(index) if k != i}
            for move in moves:
                node = index[i] + move - 1
                node = np.where(periodic, np.mod(node, shape), node)
                if np.any((node < 0) | (node >= shape)) or tuple(node) in others:
                    continue
                candidate = index.copy()
                candidate[i] = node
                v = value(candidate)
                if v < best * (1 - 1e-12) and (found is None or v < found[1]):
                    found = (candidate, v)
        if found is None:
            break
        index, best = found
    return lower + index * spacing, best


#: Adam steps per compiled call: a signal (Ctrl-C) is handled between calls, so a search on a
#: large state stops within one chunk's time instead of one start's
CHUNK = 20


def _optimise(model, params, grid, **options):
    """Adam from one start: ``(best params, best value, values)``, ``values`` those of the
    iterates before each step (so ``best`` is one of them or the final iterate). Runs in
    compiled chunks of :data:`CHUNK` steps (the same steps as one scan)."""
    carry = _begin(params, grid, **options)
    values, done = [], 0
    while done < options["iterations"]:
        length = min(CHUNK, options["iterations"] - done)
        carry, chunk = _steps(model, carry, grid, length=length, **options)
        values.append(chunk)
        done += length
    best_params, best_value = _end(model, carry)
    return best_params, best_value, jnp.concatenate(values)


def _adam(iterations, learning_rate):
    return optax.adam(optax.cosine_decay_schedule(learning_rate, iterations, alpha=0.01))


def _project(params, grid, min_width):
    """Positions kept in the domain as training keeps them (:meth:`Grid.clip`), widths at
    least ``min_width``."""
    return {
        "position": grid.clip(params["position"]),
        "width": jnp.maximum(params["width"], min_width),
    }


def _keep_better(best, candidate):
    (best_params, best_value), (params, value) = best, candidate
    better = value < best_value  # False for NaN
    best_params = jax.tree.map(lambda b, p: jnp.where(better, p, b), best_params, params)
    return best_params, jnp.where(better, value, best_value)


_STATIC = ("grid", "iterations", "learning_rate", "widths", "min_width")


@functools.partial(jax.jit, static_argnames=_STATIC)
def _begin(params, grid, *, iterations, learning_rate, widths, min_width):
    params = _project(params, grid, min_width)
    state = _adam(iterations, learning_rate).init(params)
    return params, state, (params, jnp.asarray(math.inf, params["position"].dtype))


@functools.partial(jax.jit, static_argnames=("length", *_STATIC))
def _steps(model, carry, grid, *, length, iterations, learning_rate, widths, min_width):
    optimizer = _adam(iterations, learning_rate)

    def step(carry, _):
        params, state, best = carry
        value, grad = jax.value_and_grad(lambda p: lq_value(model, p))(params)
        if not widths:
            grad = {**grad, "width": jnp.zeros_like(grad["width"])}
        best = _keep_better(best, (params, value))
        updates, state = optimizer.update(grad, state, params)
        params = _project(optax.apply_updates(params, updates), grid, min_width)
        return (params, state, best), value

    return jax.lax.scan(step, carry, None, length=length)


@jax.jit
def _end(model, carry):
    params, _, best = carry
    return _keep_better(best, (params, lq_value(model, params)))
