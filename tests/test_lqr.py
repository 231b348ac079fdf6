"""The exact LQ baselines (stso_jax.baselines): the LQR's value against the library's own Monte
Carlo, against a brute-force minimisation, and the Riccati value's gradient against finite
differences."""

import dataclasses
import itertools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from conftest import with_coloured_noise

import stso_jax as stso
from stso_jax import problems
from stso_jax.baselines import (
    initial_moments,
    lq_codesign,
    lq_gaps,
    lq_model,
    lq_value,
    lqr,
    node_search,
    objective_samples,
    riccati,
)
from stso_jax.policies import TimeVaryingAffine
from stso_jax.problems.eb1d import EB1DConfig
from stso_jax.problems.heat1d import Heat1DConfig
from stso_jax.problems.heat2d import Heat2DConfig
from stso_jax.rollouts import rollout_keys

# Shrunk registered problems: heat1d and eb1d (dense step, and the beam's exponential step with
# no symmetric eigenbasis) and heat2d with its random initial field (separable solve, rollouts
# in modal coordinates).
SHRUNK = {
    "heat1d": Heat1DConfig(n_points=16, dt=0.02, horizon=0.2),
    "heat2d": Heat2DConfig(n=8, dt=0.05, horizon=0.5),
    "eb1d": EB1DConfig(n_points=16, horizon=0.2),
}
N_PATHS = 8000


def _shrunk(name):
    """A SHRUNK problem; ``NAME-coloured``: the same (heat2d with the spectral solve, whose
    basis is the covariance's, so that it rolls out modally) with Q-Wiener noise of a power law
    (``alpha = 1``), which changes the step noise to ``B Q B^T`` and the energy's Gram matrix
    to ``F^T Q^{-1} F dV``."""
    base, _, coloured = name.partition("-")
    config = SHRUNK[base]
    if coloured and base == "heat2d":  # the spectral solve: modal rollouts under Q
        config = dataclasses.replace(config, solver="spectral")
    problem = problems.get(base).build(config)
    if not coloured:
        return problem
    return with_coloured_noise(problem, 1.0, name=f"{base}-coloured")


def _f64(tree):
    return jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), tree)


def _distinct_actuators(problem, seed=0):
    """Actuators off the grid nodes, at distinct positions (generic footprints)."""
    return problem.init_design(jax.random.key(seed), snap=False)["actuators"]


def _monte_carlo(problem, design, key, n_paths):
    traj = jax.jit(lambda k: stso.batch_rollout(problem, design, k, n_paths))(key)
    samples = np.asarray(traj.state_cost + 0.5 * traj.energy_term)
    return samples.mean(), samples.std(ddof=1) / np.sqrt(n_paths)


@pytest.mark.slow
@pytest.mark.parametrize("name", [*sorted(SHRUNK), "heat1d-coloured", "heat2d-coloured"])
def test_lqr_value_equals_monte_carlo_of_its_policy_and_a_wrong_model_fails(name):
    """E[J + P/2] of the LQR policy, rolled out by the library (its own step, noise, cost and,
    for heat2d, modal coordinates and random initial field), is within 4 standard errors of the
    Riccati value (a false alarm has probability 6e-5 for a correct model); under coloured
    noise (heat1d in state coordinates, heat2d with its spectral solve in the covariance's own
    modal ones) that needs the model's Q in both the noise and the energy. The same check
    rejects the value of a model with the noise variance halved: the gains are the same
    (certainty equivalence), only the predicted noise cost is wrong, by 6.7 (eb1d, whose cost
    is mostly the deterministic oscillation) to 17 standard errors here. For heat2d a model
    without the initial field's covariance fails too (by 6 standard errors). Measured |z| of
    the correct models: 0.2 to 0.8. Slow (8-18 s on the 2-core CPU under load): 8000 rollouts
    and the compilations of the model, the LQR and the rollout."""
    with jax.enable_x64(True):
        problem = _shrunk(name)
        model = lq_model(problem)
        solution = lqr(problem, _distinct_actuators(problem), model=model)
        mean, se = _monte_carlo(solution.problem, solution.design, jax.random.key(1), N_PATHS)
        assert abs(mean - solution.value) < 4 * se

        if name.endswith("-coloured"):
            # the model of the same problem with white noise: its value is what the LQ
            # baseline reported before it knew Q
            white = lqr(_shrunk(name.split("-")[0]), solution.design)
            assert abs(mean - white.value) > 4 * se
        else:
            halved = dataclasses.replace(model, noise_variance=model.noise_variance / 2)
            wrong = lqr(problem, solution.design, model=halved)
            np.testing.assert_allclose(wrong.feedback, solution.feedback, rtol=1e-9, atol=1e-12)
            assert abs(mean - wrong.value) > 4 * se
        if name.startswith("heat2d"):
            assert np.any(model.initial_covariance)
            fixed = dataclasses.replace(model, initial_covariance=0 * model.initial_covariance)
            assert abs(mean - lqr(problem, solution.design, model=fixed).value) > 4 * se


class _GaussianInitial:
    """``key -> mean + L xi``, ``xi ~ N(0, I)``: a random initial state with known moments."""

    def __init__(self, mean, factor):
        self.mean, self.factor = np.asarray(mean), np.asarray(factor)

    def __call__(self, key):
        xi = jax.random.normal(key, (self.factor.shape[1],))
        return jnp.reshape(self.mean.reshape(-1) + jnp.asarray(self.factor) @ xi, self.mean.shape)

    def moments(self):
        return self.mean, self.factor @ self.factor.T


def _tiny(kind):
    """6 nodes, 1 actuator, 3 steps; a full-rank random initial state (so every gain K_n is
    identifiable), and for the heat equation a boundary forcing (offset c != 0) and a
    terminal cost. Returns the problem and its chain as matrices built by hand:
    ``x' = A x + B w + c`` and the footprint map ``F`` (m, 1)."""
    grid = stso.Grid1D(6, 1.0, "dirichlet")
    rng = np.random.default_rng(3)
    actuation = stso.GaussianActuation(grid, 1, gain=3.0, width=0.2)
    actuators = {"position": np.array([[0.4]]), "width": np.array([0.2])}
    footprint = np.exp(-((grid.x - 0.4) ** 2) / (2 * 0.2**2))
    if kind == "heat":
        initial = _GaussianInitial(0.3 * rng.normal(size=(1, 6)), 0.2 * rng.normal(size=(6, 6)))
        spde = stso.HeatEquation(
            grid, 0.05, diffusivity=0.3, boundary_values=(0.5, 0.0), initial=initial
        )
        cost = stso.region_tracking_cost(grid, [((0.5, 0.9), 1.0)], kappa=20.0, terminal_kappa=5.0)
        a = spde.implicit_solve.inverse
        b = a
        c = a @ (spde.dt * spde.boundary_forcing)
        f = footprint[:, None]
    else:
        initial = _GaussianInitial(0.1 * rng.normal(size=(2, 6)), 0.1 * rng.normal(size=(12, 12)))
        spde = stso.EulerBernoulliBeam(
            grid,
            0.01,
            kelvin_voigt=1e-3,
            viscous_damping=0.5,
            initial=initial,
            scheme="exponential",
        )
        cost = stso.region_tracking_cost(grid, [((0.0, 1.0), 0.0)], kappa=1e3, n_channels=2)
        a = spde.propagator()
        b = a[:, 6:]  # the impulse enters the velocity channel, before the propagator
        c = np.zeros(12)
        f = footprint[:, None]
    policy = stso.MLP(1, hidden=(4,))
    problem = stso.Problem(spde, actuation, policy, cost, horizon=3 * spde.dt, rho=2.0)
    return problem, actuators, (a, b, c, f)


def _propagate(problem, matrices, gains, biases):
    """E[J + P/2] of u_n = K_n x_n + k_n by forward propagation of the mean and covariance,
    written from the chain's definition (no Riccati, no model extraction), and the moments
    ``(mu_n, Sigma_n)`` of ``x_n``, ``n < K``."""
    a, b, c, f = (jnp.asarray(m) for m in matrices)
    dt, dV, rho = problem.dt, problem.grid.dV, problem.rho
    g = dt * b @ f
    gram = f.T @ f * dV
    noise = dt / (rho * dV) * b @ b.T
    cost = problem.cost
    weight = jnp.asarray(cost.weight).reshape(-1) * dV
    terminal = 0.0
    if cost.terminal_weight is not None:
        terminal = jnp.asarray(cost.terminal_weight).reshape(-1) * dV
    target = jnp.asarray(np.broadcast_to(cost.target, problem.spde.state_shape)).reshape(-1)
    mean, cov = (jnp.asarray(m) for m in initial_moments(problem.spde))
    total, moments = 0.0, []
    for n in range(problem.n_steps):
        moments.append((mean, cov))
        k_n, b_n = gains[n], biases[n]
        u_mean = k_n @ mean + b_n
        u_second = k_n @ cov @ k_n.T + jnp.outer(u_mean, u_mean)
        total = total + 0.5 * dt * jnp.trace(gram @ u_second)
        closed = a + g @ k_n
        mean = closed @ mean + g @ b_n + c
        cov = closed @ cov @ closed.T + noise
        q = weight * dt + (terminal if n == problem.n_steps - 1 else 0.0)
        total = total + jnp.sum(q * jnp.diagonal(cov)) + jnp.sum(q * (mean - target) ** 2)
    return total, moments


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["heat", "beam"])
def test_lqr_equals_brute_force_minimum_over_affine_policies(kind):
    """Minimise E[J + P/2] over all time-varying affine policies (21 or 39 parameters) with the
    objective propagated forward from hand-built matrices, by Newton trust-region steps with
    the exact Hessian until a step no longer improves (gradient < 1e-8): the minimum equals
    the Riccati value to 1e-10 relative, and the minimiser its controls (below). The heat
    case has a boundary offset and a terminal cost (model in the eigenbasis), the beam a
    non-symmetric step (dense model). Slow (9-16 s on the 2-core CPU under load): compiling the
    objective's Hessian."""
    with jax.enable_x64(True):
        problem, actuators, matrices = _tiny(kind)
        solution = lqr(problem, actuators)
        n = matrices[0].shape[0]
        steps = problem.n_steps

        def unpack(theta):
            return theta[: steps * n].reshape(steps, 1, n), theta[steps * n :].reshape(steps, 1)

        def objective(theta):
            return _propagate(problem, matrices, *unpack(theta))[0]

        value, gradient, hessian = (
            jax.jit(f) for f in (objective, jax.grad(objective), jax.hessian(objective))
        )
        result = scipy.optimize.minimize(
            lambda th: float(value(jnp.asarray(th))),
            np.zeros(steps * (n + 1)),
            jac=lambda th: np.asarray(gradient(jnp.asarray(th))),
            hess=lambda th: np.asarray(hessian(jnp.asarray(th))),
            method="trust-exact",
            options={"gtol": 1e-12},
        )
        assert np.abs(result.jac).max() < 1e-8  # converged (to rounding: no further step)
        np.testing.assert_allclose(result.fun, solution.value, rtol=1e-10)
        # The policies agree where the state goes: E|u_bf - u_lqr|^2 over x_n of the optimal
        # closed loop, relative to E|u|^2, below 1e-10 (controls within 1e-5 RMS). Around its
        # minimum the objective is quadratic, so a relative control error e raises it by ~e^2
        # of the control cost: a search converged to rounding (1e-16) resolves e^2 ~ 1e-13
        # (measured up to 5e-12 on the beam, whose gains on the overdamped modes the state
        # barely visits are pinned only to ~1e-5; 2e-21 on the heat equation).
        gains, biases = unpack(result.x)
        feedback = solution.feedback.reshape(steps, 1, n)
        _, moments = _propagate(problem, matrices, feedback, solution.offset)
        for (mean, cov), dk, db, k, b in zip(
            moments, gains - feedback, biases - solution.offset, feedback, solution.offset
        ):
            mean, cov = np.asarray(mean), np.asarray(cov)
            error = np.trace(dk @ cov @ dk.T) + np.sum((dk @ mean + db) ** 2)
            size = np.trace(k @ cov @ k.T) + np.sum((k @ mean + b) ** 2)
            assert error < 1e-10 * size
        # the returned policy is these gains: the library's rollout applies u = gain * output
        x = jnp.asarray(np.random.default_rng(0).normal(size=problem.spde.state_shape))
        u = solution.problem.controls(solution.design["policy"], x, 2 * problem.dt)
        np.testing.assert_allclose(u, feedback[2] @ x.reshape(-1) + solution.offset[2], rtol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["heat", "beam"])
def test_lq_value_gradient_equals_finite_differences_and_autodiff(kind):
    """d V / d (positions, widths) of lq_value (heat, an eigenbasis model: the envelope-theorem
    VJP, also against plain autodiff of the recursion, the same maths to rounding: 1e-9; the
    beam, a dense model: autodiff) against central differences
    with h = 1e-6: truncation ~h^2 |V'''| is below 1e-9 relative, and the rounding of the
    two values, ~20 eps |V| each for a recursion of a few hundred operations, gives the
    absolute tolerance 20 eps |V| / h (the beam's width derivatives are that small). Slow
    (6-8 s on the 2-core CPU under load): three compilations of the recursion."""
    with jax.enable_x64(True):
        problem, _, _ = _tiny(kind)
        problem = stso.Problem(
            problem.spde,
            stso.GaussianActuation(problem.grid, 2, gain=3.0),
            stso.MLP(2, hidden=(4,)),
            problem.cost,
            horizon=problem.horizon,
            rho=problem.rho,
        )
        model = lq_model(problem)
        actuators = {"position": jnp.array([[0.3], [0.62]]), "width": jnp.array([0.15, 0.25])}
        value = jax.jit(lambda a: lq_value(model, a))
        grad = jax.jit(jax.grad(lambda a: lq_value(model, a)))(actuators)
        autodiff = jax.jit(jax.grad(lambda a: riccati(model, a).value))(actuators)
        h = 1e-6
        atol = 20 * np.finfo(np.float64).eps * abs(float(value(actuators))) / h
        for group in ("position", "width"):
            np.testing.assert_allclose(grad[group], autodiff[group], rtol=1e-9)
            shape = actuators[group].shape
            flat = np.asarray(actuators[group]).reshape(-1)
            numeric = [
                (
                    float(value({**actuators, group: (flat + h * e).reshape(shape)}))
                    - float(value({**actuators, group: (flat - h * e).reshape(shape)}))
                )
                / (2 * h)
                for e in np.eye(flat.size)
            ]
            np.testing.assert_allclose(
                np.asarray(grad[group]).reshape(-1), numeric, rtol=1e-6, atol=atol
            )


@pytest.mark.slow
def test_coincident_actuators_act_as_one():
    """Two footprints at one node with one width are one actuator: P and the force depend on
    u_1 + u_2 only, so the optimum equals that of a single actuator (H is singular; the
    pseudo-inverse path)."""
    with jax.enable_x64(True):
        problem = problems.get("heat1d").build(dataclasses.replace(SHRUNK["heat1d"], n_actuators=2))
        single = problems.get("heat1d").build(dataclasses.replace(SHRUNK["heat1d"], n_actuators=1))
        node = problem.grid.x[7]
        pair = {"position": np.array([[node], [node]]), "width": np.array([0.05, 0.05])}
        one = {"position": np.array([[node]]), "width": np.array([0.05])}
        value = lqr(problem, pair).value
        assert np.isfinite(value)
        np.testing.assert_allclose(value, lqr(single, one).value, rtol=1e-9)


def test_problems_that_are_not_linear_quadratic_are_refused():
    """Burgers' advection is not affine, Nagumo's reaction neither; a non-tracking cost and a
    random initial state without moments are refused with a message saying which part."""
    with pytest.raises(ValueError, match="not affine"):
        lq_model(problems.build("burgers1d", problems.get("burgers1d").config_type(n_points=16)))
    with pytest.raises(ValueError, match="not affine"):
        lq_model(problems.build("nagumo1d", problems.get("nagumo1d").config_type(n_points=16)))

    class Quartic(stso.AbstractCost):
        def running(self, t, x):
            return jnp.sum(x**4)

    base = problems.get("heat1d").build(SHRUNK["heat1d"])
    quartic = stso.Problem(
        base.spde, base.actuation, base.policy, Quartic(), horizon=base.horizon, rho=base.rho
    )
    with pytest.raises(ValueError, match="TrackingCost"):
        lq_model(quartic)
    grid = base.grid
    spde = stso.HeatEquation(grid, base.dt, initial=lambda key: jax.random.normal(key, grid.shape))
    random_start = stso.Problem(
        spde, base.actuation, base.policy, base.cost, horizon=base.horizon, rho=base.rho
    )
    with pytest.raises(ValueError, match="moments"):
        lq_model(random_start)
    # a source switched on for the last tenth of the horizon: affine at every time, but not
    # time-invariant; each step time is probed (one random step per scale missed this one)
    n_steps = round(base.horizon / base.dt)
    late = stso.SemilinearSPDE(
        grid,
        base.dt,
        linear=base.spde.linear,
        nonlinear=lambda t, x: 20.0 * (t >= (n_steps - 1) * base.dt - 1e-9) * jnp.ones_like(x),
        initial_state=lambda key: jnp.zeros((1, *grid.shape)),
    )
    switched = stso.Problem(
        late, base.actuation, base.policy, base.cost, horizon=base.horizon, rho=base.rho
    )
    with pytest.raises(ValueError, match=rf"varies in time: at step {n_steps - 1} "):
        lq_model(switched)
    # linear-quadratic but too large for dense matrices: refused before anything is built
    large = problems.build("heat3d", problems.get("heat3d").config_type(n=13))
    with pytest.raises(ValueError, match=r"'heat3d' has 2197 state values, over the 2048"):
        lq_model(large)
    # what stso eval --baseline lqr says: too large, not 'needs a linear-quadratic problem'
    from stso_jax.training.run import _lq_model

    with pytest.raises(ValueError, match=r"^baseline 'lqr': problem 'heat3d' has 2197 state"):
        _lq_model(large)


def test_time_varying_affine_uses_the_gain_of_each_step():
    """The policy reads step n from t / T = n dt / T as the rollout forms it in float32, for
    every step of a 100-step horizon."""
    n_steps = 100
    policy = TimeVaryingAffine(1, n_steps)
    params = {
        "params": {
            "feedback": jnp.zeros((n_steps, 1, 3)),
            "offset": jnp.arange(n_steps)[:, None] * 1.0,
        }
    }
    t = jnp.arange(n_steps, dtype=jnp.float32) * jnp.float32(0.01) / 1.0
    out = jax.vmap(lambda tau: policy.apply(params, jnp.ones((1, 3)), tau))(t)
    np.testing.assert_array_equal(np.asarray(out[:, 0]), np.arange(n_steps))


@pytest.mark.slow
def test_lq_codesign_finds_the_best_position_of_a_scan():
    """One actuator: the co-design optimum is at least as good as the best of 201 evenly spaced
    positions and within 1e-6 relative of a golden-section refinement around it. Slow (9 s
    on the 2-core CPU under load): 450 value-and-gradient steps and their compilation."""
    with jax.enable_x64(True):
        problem = problems.get("heat1d").build(dataclasses.replace(SHRUNK["heat1d"], n_actuators=1))
        model = lq_model(problem)
        width = jnp.array([problem.actuation.width])
        grid_x = np.linspace(problem.grid.lower[0], problem.grid.upper[0], 201)
        values = jax.jit(
            jax.vmap(lambda x: lq_value(model, {"position": x[None, None], "width": width}))
        )(jnp.asarray(grid_x))
        best = int(np.argmin(values))
        scalar = jax.jit(lambda x: lq_value(model, {"position": x[None, None], "width": width}))
        refined = scipy.optimize.minimize_scalar(
            lambda x: float(scalar(jnp.asarray(x))),
            bounds=(grid_x[max(best - 1, 0)], grid_x[min(best + 1, 200)]),
            method="bounded",
            options={"xatol": 1e-9},
        )
        result = lq_codesign(problem, key=jax.random.key(0), starts=3, iterations=150, model=model)
        assert result.value <= float(values[best]) + 1e-12
        np.testing.assert_allclose(result.value, refined.fun, rtol=1e-6)
        assert result.snapped_value >= result.value - 1e-9 * abs(result.value)


@pytest.mark.slow
def test_node_search_ends_where_no_move_to_a_neighbouring_node_helps():
    """Two actuators on 12 nodes: from three starts the search ends on nodes, no worse than its
    start, where no move of one actuator by one node lowers the value (every layout valued),
    and here at the least value of all 66 layouts. Slow (8 s on the 2-core CPU, most of it
    building the model and compiling)."""
    problem = problems.get("heat1d").build(
        dataclasses.replace(SHRUNK["heat1d"], n_points=12, n_actuators=2)
    )
    model = lq_model(problem)
    x, width = problem.grid.x, np.full(2, problem.actuation.width)
    with jax.enable_x64(True):
        value = jax.jit(lambda p: lq_value(model, {"position": p, "width": jnp.asarray(width)}))
        values = np.full((12, 12), np.inf)
        for i, j in itertools.combinations(range(12), 2):
            values[i, j] = values[j, i] = float(value(jnp.array([[x[i]], [x[j]]])))
    for start, off in [((0, 1), 0.3), ((10, 11), -0.3), ((5, 6), 0.3)]:  # off nodes, dx units
        position, found = node_search(
            problem, {"position": x[list(start)][:, None] + off * problem.grid.dx, "width": width}
        )
        i, j = np.rint(position[:, 0] / problem.grid.dx - 1).astype(int)
        np.testing.assert_allclose(position[:, 0], x[[i, j]], rtol=0, atol=1e-12)
        np.testing.assert_allclose(found, values[i, j], rtol=1e-9)
        assert found <= values[start] * (1 + 1e-12)
        neighbours = [values[a, j] for a in (i - 1, i + 1) if 0 <= a < 12]
        neighbours += [values[i, b] for b in (j - 1, j + 1) if 0 <= b < 12]
        assert found <= min(neighbours)
        np.testing.assert_allclose(found, values.min(), rtol=1e-9)
    # a cap on the moves: none keeps the start on its nodes, one makes the best first move
    start = {"position": x[[0, 1]][:, None], "width": width}
    assert node_search(problem, start, model=model, max_moves=0)[1] == pytest.approx(values[0, 1])
    # the only moves: the actuator on node 1 to node 2 (node 0 has no node below, 1 is held)
    assert values[0, 2] < values[0, 1]
    position, found = node_search(problem, start, model=model, max_moves=1)
    assert found == pytest.approx(values[0, 2]) and position[1, 0] == pytest.approx(x[2])


@pytest.mark.slow
def test_lq_gaps_of_the_lqr_itself_and_of_an_untrained_design():
    """Fed its own LQR, the paired policy gap is exactly 0 (same policy, same noise) and the
    unpaired one within 4 standard errors of 0; a fresh design has a positive gap beyond its
    error, its design gap is at least its policy gap, its rollouts are keyed as
    stso.evaluate's (rollout_keys), and the result is JSON. Slow (22 s on the 2-core CPU
    under load): a co-design and three compiled rollout programs."""
    problem = problems.get("heat1d").build(dataclasses.replace(SHRUNK["heat1d"], n_actuators=2))
    design = problem.init_design(jax.random.key(0), snap=False)
    model = lq_model(problem)  # also the model of the LQR's view (same SPDE, actuation, cost)
    solution = lqr(problem, design, model=model)
    codesign = lq_codesign(
        problem,
        key=jax.random.key(0),
        initial=design["actuators"],
        starts=2,
        iterations=40,
        model=model,
    )
    options = {"key": jax.random.key(4), "rollouts": 300, "codesign": codesign, "model": model}
    own = lq_gaps(solution.problem, solution.design, **options)
    assert own["policy_gap_paired"] == 0.0
    assert abs(own["policy_gap"]) < 4 * own["policy_gap_se"]
    fresh = lq_gaps(problem, design, **options)
    json.dumps(fresh)
    # rollout r has the key of rollout r of a batch, as stso.evaluate's
    samples = objective_samples(problem, design, options["key"], 300)
    for r in (0, 299):
        traj = stso.rollout(problem, design, rollout_keys(options["key"], 300)[r])
        np.testing.assert_allclose(samples[r], traj.state_cost + 0.5 * traj.energy_term, rtol=1e-6)
    np.testing.assert_allclose(samples.mean(), fresh["objective_trained"], rtol=1e-12)
    assert fresh["policy_gap_paired"] > 4 * fresh["policy_gap_paired_se"]
    assert fresh["lq_codesign_optimum"] <= fresh["lq_optimum"]
    assert fresh["design_gap"] >= fresh["policy_gap"]
    # the paired design gap is the paired policy gap moved from V(a) to V*: V(a)(1 + g) = V*(1 + G)
    np.testing.assert_allclose(
        fresh["lq_optimum"] * (1 + fresh["policy_gap_paired"]),
        fresh["lq_codesign_optimum"] * (1 + fresh["design_gap_paired"]),
        rtol=1e-12,
    )
    # V* is reported with the layout that has it, the co-design's or, where lower, one on nodes
    stopped = dataclasses.replace(codesign, value=10 * codesign.value)  # as if stopped early
    on_nodes = lq_gaps(problem, design, **{**options, "codesign": stopped})
    assert on_nodes["lq_codesign_optimum"] == on_nodes["lq_codesign_node_optimum"]
    for gaps in (fresh, on_nodes):
        layout = {k: np.array(gaps[f"lq_codesign_{k}"]) for k in ("position", "width")}
        assert float(lq_value(model, layout)) == pytest.approx(
            gaps["lq_codesign_optimum"], rel=1e-9
        )
    assert fresh["design_gap_paired"] >= fresh["policy_gap_paired"]
    # the best layout on nodes is searched from the trained layout too: no worse than it
    assert fresh["lq_codesign_node_optimum"] <= fresh["lq_optimum"] * (1 + 1e-9)
    assert fresh["design_gap_nodes_paired"] >= fresh["policy_gap_paired"] - 1e-12
    np.testing.assert_allclose(
        fresh["lq_optimum"] * (1 + fresh["policy_gap_paired"]),
        fresh["lq_codesign_node_optimum"] * (1 + fresh["design_gap_nodes_paired"]),
        rtol=1e-12,
    )


def test_heat2d_initial_field_states_its_law():
    """heat2d's random initial field: moments() gives mean 0 and covariance L L^T; the empirical
    moments of 20000 draws agree elementwise within 5 standard errors (the standard error of
    a sample covariance entry is sqrt((S_ii S_jj + S_ij^2) / R) for a Gaussian)."""
    with jax.enable_x64(True):
        field = stso.RandomSineField(stso.Grid2D(8, 8), 0.3, 3)
        mean, covariance = field.moments()
        draws = 20000
        samples = jax.jit(jax.vmap(field))(jax.random.split(jax.random.key(0), draws))
        samples = np.asarray(samples).reshape(draws, -1)
        variance = np.diag(covariance)
        np.testing.assert_array_equal(mean, 0.0)
        assert np.all(np.abs(samples.mean(0)) < 5 * np.sqrt(variance / draws) + 1e-15)
        se = np.sqrt((np.outer(variance, variance) + covariance**2) / draws)
        assert np.all(np.abs(np.cov(samples.T) - covariance) < 5 * se + 1e-15)


def test_the_initial_law_of_an_own_equation_is_read_from_its_callable():
    # the walkthrough's trap: a moments() method on a SemilinearSPDE's initial_state callable
    # was never seen (only the library SPDEs' `initial` was), and the refusal asked for it
    grid = stso.Grid1D(6, 1.0, "dirichlet")
    rng = np.random.default_rng(0)
    initial = _GaussianInitial(rng.normal(size=(1, 6)), 0.1 * rng.normal(size=(6, 6)))
    spde = stso.SemilinearSPDE(
        grid, 0.05, linear=lambda x: stso.laplacian(x[0], grid)[None], initial_state=initial
    )
    mean, covariance = initial_moments(spde)
    np.testing.assert_array_equal(mean, initial.mean.reshape(-1))
    np.testing.assert_array_equal(covariance, initial.moments()[1])

    class Shifted(stso.SemilinearSPDE):  # X_0 is no longer what moments() describes
        def initial_state(self, key):
            return super().initial_state(key) + 5.0

    shifted = Shifted(grid, 0.05, linear=spde.linear, initial_state=initial)
    with pytest.raises(ValueError, match="initial_state is not its initial callable"):
        initial_moments(shifted)


def test_bad_baseline_options_are_value_errors():
    """Checked on the host, before anything is compiled, naming the parameter."""
    problem = problems.get("heat1d").build(SHRUNK["heat1d"])
    design = problem.init_design(jax.random.key(0))
    with pytest.raises(ValueError, match="starts"):
        lq_codesign(problem, key=jax.random.key(0), starts=0)
    with pytest.raises(ValueError, match="learning_rate"):
        lq_codesign(problem, key=jax.random.key(0), learning_rate=-1.0)
    with pytest.raises(ValueError, match="rollouts"):
        lq_gaps(problem, design, key=jax.random.key(0), rollouts=1)
    with pytest.raises(ValueError, match="actuators.position"):
        lqr(problem, {"position": np.full((4, 1), 3.0), "width": np.full(4, 0.05)})


@pytest.mark.slow
def test_lq_codesign_wraps_positions_round_a_periodic_axis():
    """A target centred on the seam x = 0 of a ring: by symmetry V(x) = V(-x), the optimum is
    x = 0, and a start just below L must cross the seam to reach it (clipped to the node range
    it stopped at L - dx, a worse value)."""
    grid = stso.Grid1D(16, 1.0, "periodic")
    spde = stso.SemilinearSPDE(
        grid,
        0.05,
        linear=lambda x: 0.02 * stso.laplacian(x[0], grid)[None] - 0.5 * x,
        initial_state=lambda key: jnp.zeros((1, 16)),
    )
    regions = [((0.0, 0.13), 1.0), ((0.87, 0.99), 1.0)]  # nodes -2 dx ... 2 dx round the seam
    cost = stso.region_tracking_cost(grid, regions, kappa=100.0)
    actuation = stso.GaussianActuation(grid, 1, gain=5.0, width=0.1)
    problem = stso.Problem(spde, actuation, stso.MLP(1), cost, horizon=0.5, rho=100.0)
    model = lq_model(problem)
    start = {"position": np.array([[1.0 - 1.3 * grid.dx]]), "width": np.array([0.1])}
    result = lq_codesign(
        problem, key=jax.random.key(0), initial=start, starts=1, iterations=100, model=model
    )
    (x,) = result.position[0]
    assert 0.0 <= x < 1.0 and min(x, 1.0 - x) < 0.05 * grid.dx
    with jax.enable_x64(True):
        edge = {"position": jnp.array([[1.0 - grid.dx]]), "width": jnp.array([0.1])}
        assert result.value < float(lq_value(model, edge)) * (1 - 1e-3)
    np.testing.assert_allclose(result.snapped_position, [[0.0]])
    np.testing.assert_allclose(result.node_position, [[0.0]])
    assert result.node_value <= result.snapped_value * (1 + 1e-9)
    # the search on nodes crosses the seam too: from L - 3 dx it steps up to the node at 0
    position, _ = node_search(
        problem, {"position": np.array([[1.0 - 3 * grid.dx]]), "width": np.array([0.1])}
    )
    np.testing.assert_allclose(position, [[0.0]])


def test_an_lqr_whose_rollouts_miss_its_exact_value_is_refused():
    """The LQR's J + P/2 on the problem's rollouts has mean exactly V(a); 6 standard errors
    off (by chance about 2e-9), the rollouts are another system and no gap is reported."""
    from stso_jax.baselines.gaps import _check_exact_value

    samples = np.random.default_rng(0).normal(10.0, 1.0, 1000)
    se = float(np.std(samples, ddof=1) / np.sqrt(1000))
    _check_exact_value(float(np.mean(samples)) + 3 * se, samples, se)  # 3 se: chance
    with pytest.raises(ValueError, match="more than 6 standard errors apart"):
        _check_exact_value(float(np.mean(samples)) + 7 * se, samples, se)
    with pytest.raises(ValueError, match="no LQ gap is reported"):
        _check_exact_value(10.0, np.array([np.inf, 1.0]), 1.0)
