"""How far a trained design is from the LQ optima: the policy gap and the design gap.

For a linear-quadratic problem (heat1d, heat2d, eb1d, cdr1d, heat3d at n <= 12) and a trained
design with actuators ``a`` and objective ``E[J + P/2] = O``, measured by Monte Carlo on
held-out noise,

    policy gap = (O - V(a)) / V(a),        design gap = (O - V*) / V*,

with ``V(a)`` the exact LQ optimum at the trained actuators (:func:`~stso_jax.baselines.lqr`)
and ``V* = min_a V(a)`` the LQ co-design optimum (:func:`~stso_jax.baselines.lq_codesign`).
``V(a)`` is the least expected cost any policy can reach with those actuators, so the policy
gap is >= 0 up to Monte Carlo error, and the design gap >= the policy gap. ``V*`` is a minimum
over positions anywhere, which a layout on grid nodes may not reach; the *design gap on nodes*
``(O - V_nodes) / V_nodes`` is measured from the best layout on nodes found instead
(:func:`~stso_jax.baselines.codesign.node_search`, started from the trained layout too, so
for a trained layout on nodes, as training keeps them, ``V_nodes <= V(a)`` and that gap is >=
the policy gap as well).

The *placement gap* ``(V(a) - V*) / V*`` (and ``(V(a) - V_nodes) / V_nodes`` on nodes) is
exact, with no Monte Carlo in it: how much the best policy at the trained actuators costs above
the best layout's, the part of the design gap that the placement alone accounts for.

The *paired* estimates replace ``O - V(a)`` by the mean per-rollout difference between the
trained design and the LQR on the same noise (whose expectation is the same, since the LQR's
expected objective is exactly ``V(a)``): ``policy_gap_paired = mean(O_r - O^LQR_r) / V(a)`` and
``design_gap_paired = (mean(O_r - O^LQR_r) + V(a) - V*) / V*``. Both systems feel the same
noise, so the difference has a standard error tens of times smaller than ``O``'s own (heat1d:
0.02 % against 0.5 % of the objective over 1000 rollouts); these are the gaps ``stso eval
--baseline lqr`` prints.

Rollout ``r`` uses the key of rollout ``r`` of a batch
(:func:`~stso_jax.rollouts.rollout_keys`), as :func:`stso_jax.evaluation.evaluate` does, so
with the evaluation's key the trained objective is that of ``stso eval``'s held-out rollouts,
and the LQR policy is rolled out on the same noise (common random numbers): the paired
estimate of ``O - V(a)`` from the two has a much smaller standard error than ``O``'s own.
"""

from __future__ import annotations

import functools
import math
import time

import jax
import numpy as np

from stso_jax import _checks
from stso_jax.baselines.codesign import CodesignResult, lq_codesign, node_search
from stso_jax.baselines.linear_model import LQModel, lq_model
from stso_jax.baselines.lqr import lqr
from stso_jax.problem import Design, Problem
from stso_jax.rollouts import keyed_rollouts, rollout_keys

CHUNK = 256  # rollouts per compiled batch


def objective_samples(problem: Problem, design: Design, key: jax.Array, n_rollouts: int):
    """``J + P/2`` of rollout ``r < n_rollouts`` with key ``rollout_keys(key, R)[r]`` (NumPy
    ``(R,)``), in chunks of ``CHUNK`` rollouts (one compilation per problem)."""
    _checks.positive_int("n_rollouts", n_rollouts)
    size = min(CHUNK, n_rollouts)
    n_chunks = -(-n_rollouts // size)
    keys = rollout_keys(key, n_chunks * size)
    chunk = _chunk_objectives(problem)
    parts = [np.asarray(chunk(design, keys[c * size : (c + 1) * size])) for c in range(n_chunks)]
    return np.concatenate(parts)[:n_rollouts].astype(np.float64)


@functools.lru_cache(maxsize=8)
def _chunk_objectives(problem: Problem):
    """The jitted ``(design, keys) -> J + P/2`` per rollout, cached per problem."""

    @jax.jit
    def chunk(design, keys):
        traj = keyed_rollouts(problem, design, keys)
        return traj.state_cost + 0.5 * traj.energy_term

    return chunk


def lq_gaps(
    problem: Problem,
    design: Design,
    *,
    key: jax.Array,
    rollouts: int = 1000,
    trained: np.ndarray | None = None,
    codesign: CodesignResult | None = None,
    model: LQModel | None = None,
) -> dict:
    """The policy and design gaps of a trained ``design`` (module docstring), JSON-ready.

    Args:
        problem: a linear-quadratic problem (``ValueError`` otherwise, before any rollout).
        design: the trained design.
        key: held-out evaluation key (e.g. :func:`~stso_jax.keys.evaluation_key`).
        rollouts: R (>= 2) held-out rollouts of the trained design and of the LQR.
        trained: the trained design's ``J + P/2`` per rollout on those keys, if already known
            (an :class:`~stso_jax.evaluation.Evaluation`'s ``controlled.objective`` with the
            same key); None rolls them out.
        codesign: a precomputed :func:`~stso_jax.baselines.lq_codesign` result (its own
            starts, iterations, widths); None runs it with its defaults, its first start at
            the trained actuators and the others drawn with ``key(0)``.
        model: the problem's :func:`~stso_jax.baselines.lq_model`, if already built.

    Returns:
        ``objective_trained`` and ``_se`` (mean and standard error of ``J + P/2``),
        ``lq_optimum`` (exact, at the trained actuators), ``lq_optimum_monte_carlo`` and
        ``_se`` (the LQR on the same noise), ``policy_gap`` and ``_se``,
        ``policy_gap_paired`` and ``_se`` (from the per-rollout differences),
        ``lq_codesign_optimum`` (``V*``, the least value found: the co-design's, or the best
        layout on nodes' where that is lower) and its layout, ``lq_codesign_position`` and
        ``lq_codesign_width``, ``lq_codesign_snapped_optimum``,
        ``lq_codesign_snapped_position``, ``lq_codesign_start_values``, ``design_gap`` and
        ``_se``, ``design_gap_paired`` and ``_se``, ``design_gap_snapped``,
        ``lq_codesign_node_optimum``, ``lq_codesign_node_position`` and ``_width`` (the best
        layout on nodes found: :func:`~stso_jax.baselines.codesign.node_search` from the
        snapped optimum and from the trained layout, so never worse than the ``lq_optimum``
        of a trained layout on nodes), ``design_gap_nodes``, ``design_gap_nodes_paired`` and
        ``_se`` (the gap to it, which a design on nodes can close), ``placement_gap`` and
        ``placement_gap_nodes`` (exact: ``V(a)`` over ``V*`` and over ``V_nodes``), the trained
        ``actuator_positions`` and ``actuator_widths``, ``rollouts``, and the seconds the LQ
        computations took.
    """
    _checks.positive_int("rollouts", rollouts, minimum=2)
    design = jax.device_get(design)
    problem.check_design(design)
    if trained is not None:
        trained = np.asarray(trained, np.float64)
        _checks.shape("trained", trained.shape, (rollouts,))
    start = time.perf_counter()
    model = model if model is not None else lq_model(problem)
    at_actuators = lqr(problem, design["actuators"], model=model)
    lqr_seconds = time.perf_counter() - start
    root = math.sqrt(rollouts)

    def se(samples):
        return float(np.std(samples, ddof=1) / root)

    optimal = objective_samples(at_actuators.problem, at_actuators.design, key, rollouts)
    _check_exact_value(at_actuators.value, optimal, se(optimal))
    given = codesign is not None
    start = time.perf_counter()
    if not given:
        codesign = lq_codesign(
            problem, key=jax.random.key(0), initial=design["actuators"], model=model
        )
    codesign_seconds = 0.0 if given else time.perf_counter() - start
    # layouts as (position, width, value); the codesign's node searches keep its widths
    on_nodes = [(codesign.node_position, codesign.width, codesign.node_value)]
    if given:
        # a codesign of another start: the trained layout's own neighbourhood is searched too,
        # so the best layout on nodes is never worse than the trained one
        position, found = node_search(problem, design["actuators"], model=model)
        on_nodes.append((position, np.asarray(design["actuators"]["width"]), found))
    node_position, node_width, node_value = min(on_nodes, key=lambda layout: layout[2])
    # V* is the least value found anywhere: a layout on nodes found lower is that
    best_position, best_width, best = min(
        [
            (codesign.position, codesign.width, codesign.value),
            (node_position, node_width, node_value),
        ],
        key=lambda layout: layout[2],
    )

    if trained is None:
        trained = objective_samples(problem, design, key, rollouts)
    value = at_actuators.value
    mean = float(np.mean(trained))
    difference = trained - optimal
    return {
        "rollouts": rollouts,
        "objective_trained": mean,
        "objective_trained_se": se(trained),
        "lq_optimum": value,
        "lq_optimum_monte_carlo": float(np.mean(optimal)),
        "lq_optimum_monte_carlo_se": se(optimal),
        "policy_gap": (mean - value) / value,
        "policy_gap_se": se(trained) / value,
        "policy_gap_paired": float(np.mean(difference)) / value,
        "policy_gap_paired_se": se(difference) / value,
        "lq_codesign_optimum": best,
        "lq_codesign_position": np.asarray(best_position).tolist(),
        "lq_codesign_width": np.asarray(best_width).tolist(),
        "lq_codesign_snapped_optimum": codesign.snapped_value,
        "lq_codesign_snapped_position": codesign.snapped_position.tolist(),
        "lq_codesign_start_values": codesign.start_values.tolist(),
        "design_gap": (mean - best) / best,
        "design_gap_se": se(trained) / best,
        "design_gap_paired": (float(np.mean(difference)) + value - best) / best,
        "design_gap_paired_se": se(difference) / best,
        "design_gap_snapped": (mean - codesign.snapped_value) / codesign.snapped_value,
        "lq_codesign_node_optimum": node_value,
        "lq_codesign_node_position": np.asarray(node_position).tolist(),
        "lq_codesign_node_width": np.asarray(node_width).tolist(),
        "design_gap_nodes": (mean - node_value) / node_value,
        "design_gap_nodes_paired": (float(np.mean(difference)) + value - node_value) / node_value,
        "design_gap_nodes_paired_se": se(difference) / node_value,
        "placement_gap": (value - best) / best,
        "placement_gap_nodes": (value - node_value) / node_value,
        "actuator_positions": np.asarray(design["actuators"]["position"]).tolist(),
        "actuator_widths": np.asarray(design["actuators"]["width"]).tolist(),
        "lqr_seconds": lqr_seconds,
        "codesign_seconds": codesign_seconds,
    }


#: How many standard errors the LQR's Monte Carlo objective may lie from its exact value: the
#: rollouts' J + P/2 under the LQR has mean exactly V(a) where the model is the problem, so a
#: larger distance (probability ~2e-9 by chance) says the rollouts are another system.
EXACT_VALUE_Z = 6.0


def _check_exact_value(value: float, samples: np.ndarray, se: float) -> None:
    """``ValueError`` if the LQR's rollouts on the problem (``samples`` of ``J + P/2``, their
    mean's standard error ``se``) disagree with its exact value beyond ``EXACT_VALUE_Z``
    standard errors (or are not finite)."""
    mean = float(np.mean(samples))
    if np.isfinite(mean) and abs(mean - value) <= EXACT_VALUE_Z * max(se, 1e-12 * abs(value)):
        return
    raise ValueError(
        f"baseline 'lqr': the LQR's rollouts on this problem average {mean:.6g} ± {se:.2g}, "
        f"but its exact value is {value:.6g} (more than {EXACT_VALUE_Z:g} standard errors "
        "apart): the rollouts are not the linear-quadratic system the exact value solves (a "
        "term of the step that varies with time or the state where the probes did not look, "
        "or a policy input the model does not see), so no LQ gap is reported"
    )
