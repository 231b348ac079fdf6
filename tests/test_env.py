"""The gymnax environment view of a problem (stso_jax.baselines.env) and PPO on it (rejax)."""

import gymnax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax import problems
from stso_jax.baselines import lqr_problem
from stso_jax.baselines.env import ProblemEnv, episode_objectives, episode_statistics
from stso_jax.baselines.ppo import make_ppo, mean_policy
from stso_jax.problems.fisher_kpp1d import FisherKPP1DConfig
from stso_jax.problems.heat1d import Heat1DConfig
from stso_jax.problems.heat2d import Heat2DConfig
from stso_jax.problems.heat3d import Heat3DConfig

SMALL = {
    "heat1d": Heat1DConfig(n_points=12, dt=0.02, horizon=0.2),  # state coordinates
    "heat2d": Heat2DConfig(n=8, dt=0.05, horizon=0.3),  # modal coordinates, random X_0
    # Q-Wiener noise: in the state's coordinates, and in the covariance's own modal ones
    "fisher_kpp1d": FisherKPP1DConfig(n_points=12, horizon=0.2, noise_alpha=1.0, n_actuators=2),
    "heat3d": Heat3DConfig(n=4, horizon=0.1, n_actuators=2),
}


def _step(env, key, state, action, params):
    """gymnax's step, either convention: ``(obs, state, reward, done, info)``."""
    out = env.step(key, state, action, params)
    if len(out) == 6:
        obs, state, reward, terminated, truncated, info = out
        return obs, state, reward, jnp.logical_or(terminated, truncated), info
    return out


@pytest.mark.slow
def test_reset_and_step_follow_gymnax_conventions():
    """Shapes and spaces, a scalar reward, the episode ending after K steps with gymnax's
    auto-reset, and reset/step jitted and vmapped over keys. Slow (11 s on the 2-core CPU
    under load): four compilations of reset and step."""
    problem = problems.get("heat1d").build(SMALL["heat1d"])
    design = problem.init_design(jax.random.key(0))
    env = ProblemEnv(problem, design)  # the observation: state and t / T
    assert isinstance(env, gymnax.environments.environment.Environment)
    params = env.default_params
    assert params.max_steps_in_episode == problem.n_steps
    obs, state = env.reset(jax.random.key(1), params)
    assert obs.shape == env.observation_space(params).shape == (13,)
    assert bool(env.observation_space(params).contains(obs))
    action = env.action_space(params).sample(jax.random.key(2))
    assert action.shape == (problem.actuation.n_actuators,) == (env.num_actions,)
    for n in range(problem.n_steps):
        obs, state, reward, done, _ = _step(env, jax.random.key(10 + n), state, action, params)
        assert reward.shape == () and jnp.isfinite(reward)
        assert bool(done) == (n == problem.n_steps - 1)
    # after the last step gymnax resets: time 0 again, the observation a fresh X_0 at t = 0
    assert int(state.time) == 0 and float(obs[-1]) == 0.0

    keys = jax.random.split(jax.random.key(3), 5)
    obs, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    assert obs.shape == (5, 13)
    actions = jax.vmap(env.action_space(params).sample)(keys)
    step = jax.jit(jax.vmap(lambda k, s, a: _step(env, k, s, a, params)))
    obs, states, rewards, dones, _ = step(keys, states, actions)
    assert obs.shape == (5, 13) and rewards.shape == (5,) and dones.shape == (5,)
    assert np.all(np.asarray(states.time) == 1)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SMALL))
def test_return_of_a_random_policy_equals_the_rollout_objective(name):
    """A random time-varying affine policy, driven step by step through gymnax's reset/step
    from one key, collects a return of exactly -(J + P/2) of rollout() of the same policy from
    the same key: the same noise path, states and controls (heat2d: in modal coordinates).
    Float64; the sums are formed in another order, so they agree to rounding (1e-12). Slow
    (10-13 s on the 2-core CPU under load): compiling the step, the rollout and the jitted
    episodes."""
    with jax.enable_x64(True):
        problem = lqr_problem(problems.get(name).build(SMALL[name]))
        design = problem.init_design(jax.random.key(0))
        rng = np.random.default_rng(5)
        feedback = design["policy"]["params"]["feedback"]
        design["policy"]["params"] = {
            "feedback": jnp.asarray(0.05 * rng.normal(size=feedback.shape)),
            "offset": jnp.asarray(rng.normal(size=design["policy"]["params"]["offset"].shape)),
        }
        env = ProblemEnv(problem, design, action_bound=1e6, observe_time=False)
        params = env.default_params
        key = jax.random.key(7)
        obs, state = env.reset(key, params)
        total, actions = 0.0, []
        for n in range(problem.n_steps):
            action = problem.policy.apply(design["policy"], obs, n / problem.n_steps)
            actions.append(action)
            obs, state, reward, _, info = _step(env, jax.random.key(100 + n), state, action, params)
            assert not bool(info["clipped"])
            total += float(reward)
        traj = stso.rollout(problem, design, key)
        np.testing.assert_allclose(
            np.asarray(actions) * problem.actuation.gain, traj.controls, rtol=1e-12
        )
        objective = float(traj.state_cost + 0.5 * traj.energy_term)
        np.testing.assert_allclose(-total, objective, rtol=1e-12)

        keys = jax.random.split(jax.random.key(8), 3)
        timed = ProblemEnv(problem, design, action_bound=1e6)

        def policy(obs):
            return problem.policy.apply(design["policy"], obs[:-1], obs[-1])

        episodes = jax.jit(lambda k: episode_objectives(timed, policy, k))(keys)
        rollouts = jax.vmap(lambda k: stso.rollout(problem, design, k))(keys)
        np.testing.assert_allclose(
            episodes, rollouts.state_cost + 0.5 * rollouts.energy_term, rtol=1e-12
        )
        # an action beyond the bound is clipped, and the step says so
        bounded = ProblemEnv(problem, design, action_bound=1.0)
        _, state = bounded.reset(key, params)
        for size, clipped in ((0.5, False), (1.5, True)):
            action = jnp.full(problem.actuation.n_actuators, size)
            assert bool(_step(bounded, key, state, action, params)[-1]["clipped"]) == clipped
        # an episode counts its clipped steps: none, every one, or those past t = T / 2 (on
        # one problem: each policy compiles an episode)
        if name != "heat1d":
            return
        n = problem.actuation.n_actuators
        for action, fraction in (
            (lambda obs: jnp.full(n, 0.5), 0.0),
            (lambda obs: jnp.full(n, 1.5), 1.0),
            (lambda obs: jnp.where(obs[-1] >= 0.5, 1.5, 0.5) * jnp.ones(n), None),
        ):
            objectives, clipped = episode_statistics(bounded, action, keys)
            np.testing.assert_array_equal(objectives, episode_objectives(bounded, action, keys))
            if fraction is None:  # the steps that start at t / T >= 1/2
                times = np.arange(problem.n_steps) / problem.n_steps
                fraction = np.mean(times >= 0.5)
                assert 0.0 < fraction < 1.0
            np.testing.assert_allclose(clipped, fraction, rtol=1e-6)


def test_bad_environment_options_are_value_errors():
    problem = problems.get("heat1d").build(SMALL["heat1d"])
    design = problem.init_design(jax.random.key(0))
    with pytest.raises(ValueError, match="action_bound"):
        ProblemEnv(problem, design, action_bound=0.0)
    with pytest.raises(ValueError, match="action_scale"):
        ProblemEnv(problem, design, action_scale=-1.0)
    with pytest.raises(ValueError, match="actuators.position"):
        ProblemEnv(problem, np.full((problem.actuation.n_actuators, 1), 2.0))


@pytest.mark.slow
def test_ppo_trains_end_to_end_on_a_tiny_problem():
    """rejax's PPO on an 8-node rod with one actuator and 5 steps, 8192 environment steps.
    Slow (13-24 s on the 2-core CPU, mostly compiling rejax's training loop). Its return
    rises (-5.8 to -0.9 measured), and its deterministic policy, evaluated on 256 held-out
    noise paths, beats the zero control by more than 8 standard errors of the difference (the
    two on common noise)."""
    grid = stso.Grid1D(8, 1.0, "dirichlet")
    spde = stso.HeatEquation(grid, 0.05, diffusivity=0.2)
    cost = stso.region_tracking_cost(grid, [((0.3, 0.7), 1.0)], kappa=10.0)
    actuation = stso.GaussianActuation(grid, 1, gain=10.0, width=0.2)
    problem = stso.Problem(
        spde, actuation, stso.MLP(1, hidden=(4,)), cost, horizon=0.25, rho=100.0, name="tiny"
    )
    actuators = {"position": np.array([[0.5]]), "width": np.array([0.2])}
    env = ProblemEnv(problem, actuators, action_bound=3.0, observe_time=True)
    algo = make_ppo(
        env,
        total_timesteps=8192,
        eval_freq=2048,
        num_envs=16,
        num_steps=2 * problem.n_steps,
        num_minibatches=4,
        num_epochs=4,
        learning_rate=3e-3,
    )
    train_state, (_, returns) = jax.jit(algo.train)(jax.random.key(0))
    returns = np.asarray(returns).mean(axis=1)
    assert returns[-1] > returns[0] + 1.0

    keys = jax.random.split(jax.random.key(9), 256)
    trained = episode_objectives(env, mean_policy(algo, train_state), keys)
    zero = episode_objectives(env, lambda obs: jnp.zeros(1), keys)
    difference = np.asarray(zero - trained)
    assert difference.mean() > 8 * difference.std(ddof=1) / np.sqrt(difference.size)
