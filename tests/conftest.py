"""Shared fixtures: small problems that compile in seconds.

Tests that need float64 tolerances wrap their body in ``jax.enable_x64(True)`` so the rest of
the suite runs in the library's default float32.
"""

import os
import shutil
import tempfile

# The suite's time is mostly XLA compiling small programs, once each (a few thousand of them,
# most single operations run eagerly). Two flags make those compiles cheap: LLVM's optimisation
# passes are most of a compile and buy little for programs that run for milliseconds (level
# 0), and XLA:CPU's MLIR fusion emitters cost more to compile than its older elemental
# emitters. Timed in turns on the 2-core machine, test_convolution, test_heat2d, test_trainer
# and test_lqr (pytest -n 2) took 110 s at level 0 and 67 s with the emitters off as well.
# Neither changes semantics: every comparison in the suite is against a closed form, a
# tolerance, or another run made the same way. Workers and the CLI subprocesses the tests
# start inherit the flags; a flag the user set is left alone.
_FLAGS = ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false")
for _flag in _FLAGS:
    if _flag.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _flag).strip()

import jax  # noqa: E402  (after XLA_FLAGS)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import stso_jax as stso  # noqa: E402

# One persistent compilation cache per test run for the CLI subprocesses the tests start (they
# inherit the environment; this process imported JAX above, so it does not use it): a run that
# is trained, killed, resumed and evaluated in fresh processes compiles the same programs each
# time (tests/test_own_problem.py: 96 s without the cache, 70 s with it, on the 2-core machine).
# In-process compiles are not cached: each runs once, and writing it would only cost time. The
# controller creates the directory before it starts the workers, which inherit it, and deletes
# it at the end; the size limit turns on JAX's file lock (filelock), so concurrent writers do
# not race. A cache the user configured is left alone.
_OWN_CACHE = "JAX_COMPILATION_CACHE_DIR" not in os.environ
if _OWN_CACHE:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="stso-tests-jax-cache-")
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"
    os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"] = str(4 * 2**30)


def pytest_unconfigure(config):
    if _OWN_CACHE and not hasattr(config, "workerinput"):
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)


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


def with_coloured_noise(problem, alpha, name=None):
    """``problem`` with Q-Wiener noise of a power law ``alpha`` (SpectralCovariance)."""
    covariance = stso.SpectralCovariance.power_law(problem.grid, alpha)
    return stso.Problem(
        problem.spde.with_noise_covariance(covariance),
        problem.actuation,
        problem.policy,
        problem.cost,
        horizon=problem.horizon,
        rho=problem.rho,
        name=name or problem.name,
    )


@pytest.fixture
def small_problem():
    return small_heat_problem()


def tree_allclose(a, b, rtol=1e-6, atol=0.0):

    leaves_a, leaves_b = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(leaves_a) == len(leaves_b)
    for x, y in zip(leaves_a, leaves_b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


def as_float64(tree):

    return jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), tree)


def short_default_run(name, config, *, iterations, rollouts=32, eval_rollouts=200, seed=0):
    """Train problem ``name`` (a shortened ``config``) with its registered learning rates and
    the default estimator; returns the mean state cost of the controlled and the uncontrolled
    system on held-out noise (the same per-rollout keys for both)."""

    from stso_jax import problems

    entry = problems.get(name)
    problem = entry.build(config)
    train = stso.RunConfig.default(name).train
    key_design, key_train, key_eval = jax.random.split(jax.random.key(seed), 3)
    design = problem.init_design(key_design)
    optimizer = stso.make_optimizer(problem.grid, train.optimizer)
    update = stso.make_update(problem, optimizer, n_rollouts=rollouts, estimator=train.estimator)
    state = optimizer.init(design)
    for i in range(iterations):
        design, state, _ = update(design, state, jax.random.fold_in(key_train, i))
    costs = [
        stso.batch_rollout(
            problem, design, key_eval, eval_rollouts, options=stso.RolloutOptions(controlled=c)
        ).state_cost
        for c in (True, False)
    ]
    return float(jnp.mean(costs[0])), float(jnp.mean(costs[1]))
