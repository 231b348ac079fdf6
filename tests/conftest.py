"""Shared fixtures: small problems that compile in seconds.

Tests that need float64 tolerances wrap their body in ``jax.enable_x64(True)`` so the rest of
the suite runs in the library's default float32.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso


def small_heat_problem(
    n_points=16, dt=0.05, horizon=0.5, rho=1.0, gain=2.0, n_actuators=2, hidden=(8, 8), kappa=10.0
):
    """A small 1D heat problem with a feedback MLP (for identities and gradient checks)."""
    grid = stso.Grid1D(n_points, 1.0, "dirichlet")
    spde = stso.HeatEquation(grid, dt, diffusivity=0.5)
    cost = stso.region_tracking_cost(grid, [((0.2, 0.4), 1.0), ((0.6, 0.8), 0.5)], kappa=kappa)
    actuation = stso.GaussianActuation(grid, n_actuators, gain=gain, width=0.1)
    policy = stso.MLP(n_actuators, hidden=hidden)
    return stso.Problem(spde, actuation, policy, cost, horizon=horizon, rho=rho, name="small")


@pytest.fixture
def small_problem():
    return small_heat_problem()


def tree_allclose(a, b, rtol=1e-6, atol=0.0):
    import jax

    leaves_a, leaves_b = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(leaves_a) == len(leaves_b)
    for x, y in zip(leaves_a, leaves_b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


def as_float64(tree):
    import jax

    return jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), tree)
