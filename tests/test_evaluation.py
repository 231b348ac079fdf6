"""Held-out evaluation: chunking does not change results, moments match a direct computation,
per-actuator effort matches its definition, and both systems see the same noise."""

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import small_heat_problem, with_coloured_noise

import stso_jax as stso
from stso_jax.evaluation import evaluate
from stso_jax.rollouts import rollout_keys


def _setup(width=0.1):
    problem = small_heat_problem(n_points=12, dt=0.1, horizon=0.5, hidden=(8,))
    design = problem.init_design(jax.random.key(1))
    design["actuators"] = {
        "position": jnp.asarray(problem.grid.snap(jnp.array([[0.2], [0.8]]))),
        "width": jnp.full((2,), width),
    }
    return problem, design


@pytest.mark.slow
def test_chunked_statistics_equal_the_unchunked_ones():
    problem, design = _setup()
    key = jax.random.key(5)
    n = 10
    # one state is 12 floats x 6 saved times x 3 (budget factor) x 4 bytes = 864 bytes, so a
    # 3000-byte budget gives chunks of 3 rollouts: 4 chunks, the last one padded by 2
    ev = evaluate(problem, design, key=key, rollouts=n, chunk_bytes=3000, n_samples=2)
    with pytest.raises(ValueError, match="key replaces seed and eval_seed"):
        evaluate(problem, design, key=key, seed=5, rollouts=n)
    direct = jax.vmap(
        lambda k: stso.rollout(problem, design, k, options=stso.RolloutOptions(save_every=1))
    )(rollout_keys(key, n))
    states = np.asarray(direct.states, np.float64)
    # float32 sums over 10 rollouts: relative rounding ~1e-6
    np.testing.assert_allclose(ev.controlled.state_cost, direct.state_cost, rtol=1e-5)
    np.testing.assert_allclose(ev.controlled.state_mean, states.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ev.controlled.state_std, states.std(0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(ev.controlled.samples, states[:2], rtol=1e-6, atol=1e-7)
    assert ev.controlled.state_cost.shape == (n,)
    np.testing.assert_allclose(ev.times, np.arange(6) * 0.1, rtol=1e-12)
    # more samples than one chunk holds: as many as it holds, with a warning that says so
    with pytest.warns(UserWarning, match=r"n_samples=5: (\d) trajectories kept whole") as caught:
        few = evaluate(problem, design, key=key, rollouts=n, chunk_bytes=3000, n_samples=5)
    kept = int(re.search(r"n_samples=5: (\d)", str(caught[0].message)).group(1))
    assert kept < 5 and few.controlled.samples.shape[0] == kept


@pytest.mark.slow
def test_effort_per_actuator_and_common_noise():
    # actuators 0.6 apart with width 0.05: the footprints' overlap exp(-0.36 / (4 * 0.0025))
    # ~ e^-36 is far below float32 resolution, so M is diagonal and sum_i P_i = P
    problem, design = _setup(width=0.05)
    ev = evaluate(problem, design, key=jax.random.key(2), rollouts=6, n_samples=6)
    c = ev.controlled
    np.testing.assert_allclose(c.effort_per_actuator.sum(1), c.control_effort, rtol=1e-5)
    footprints = problem.actuation.footprints(design["actuators"])
    diagonal = np.diag(np.asarray(stso.gram_matrix(footprints, problem.grid.dV)))
    expected = (c.sample_controls**2).sum(1) * diagonal * problem.dt
    np.testing.assert_allclose(c.effort_per_actuator, expected, rtol=1e-5)
    np.testing.assert_array_equal(ev.uncontrolled.control_effort, 0.0)
    # under Q-Wiener noise the energy is the Cameron–Martin norm |Q^{-1/2} Phi|^2; with
    # alpha = 2 on this Dirichlet grid Q^{-1/2} = I - Δ_h / lambda_1 is a 3-point stencil, so
    # the footprints stay apart and the per-actuator efforts still add up to the total
    coloured = with_coloured_noise(problem, 2.0)
    c = evaluate(coloured, design, key=jax.random.key(2), rollouts=6).controlled
    np.testing.assert_allclose(c.effort_per_actuator.sum(1), c.control_effort, rtol=1e-5)
    # a policy that outputs exactly zero makes the controlled system the uncontrolled one:
    # equal results (up to float32 rounding of two compiled programs, ~1e-7 relative) only if
    # both saw the same noise; other noise would change each cost by O(its spread, ~30%)
    silent = jax.tree.map(jnp.zeros_like, design["policy"])
    ev = evaluate(problem, {**design, "policy": silent}, key=jax.random.key(2), rollouts=6)
    np.testing.assert_allclose(ev.controlled.state_cost, ev.uncontrolled.state_cost, rtol=1e-6)
    assert np.std(ev.controlled.state_cost) > 0.1 * np.mean(ev.controlled.state_cost)


def test_summary_statistics_of_costs_near_float32s_limit_are_finite():
    """Per-rollout float32 costs of 1e25 are finite; their squares are not (float32 ends at
    3.4e38), so the spread is taken in float64: 1e25 * sqrt(p (1 - p)) for two values."""
    problem, design = _setup()
    ev = evaluate(problem, design, key=jax.random.key(2), rollouts=4, n_samples=1)
    huge = np.array([1e25, 3e25, 1e25, 3e25], np.float32)
    ev = dataclasses.replace(ev, controlled=dataclasses.replace(ev.controlled, state_cost=huge))
    summary = ev.summary()
    assert summary["state_cost_controlled_mean"] == pytest.approx(2e25, rel=1e-6)
    assert summary["state_cost_controlled_std"] == pytest.approx(1e25, rel=1e-6)
    assert np.isfinite(ev.ratio)
    # the objective J + P/2 per rollout: its mean is the means' sum, its spread that of the
    # rollouts' sums (here the effort, ~1e2, is lost against 1e25: the costs' spread)
    assert summary["objective_controlled_mean"] == pytest.approx(
        summary["state_cost_controlled_mean"] + summary["control_effort_mean"] / 2, rel=1e-12
    )
    assert summary["objective_controlled_std"] == pytest.approx(1e25, rel=1e-6)
    effort = np.array([0.0, 4.0, 0.0, 4.0], np.float32)  # J + P/2 = 1 and 3 on two rollouts each
    small = dataclasses.replace(
        ev.controlled, state_cost=np.ones(4, np.float32), control_effort=effort
    )
    small_summary = dataclasses.replace(ev, controlled=small).summary()
    assert small_summary["objective_controlled_mean"] == 2.0
    assert small_summary["objective_controlled_std"] == 1.0
    # an uncontrolled cost of exactly 0 (a cost of one's own): the ratio is inf, not an error
    zero = np.zeros(4, np.float32)
    ev = dataclasses.replace(ev, uncontrolled=dataclasses.replace(ev.uncontrolled, state_cost=zero))
    assert ev.ratio == np.inf and ev.summary()["state_cost_ratio"] == np.inf
