"""PPO (rejax) on a problem's environment view: a model-free baseline for a co-design.

An optional extra (``pip install 'stso_jax[rl]'``), not a dependency of the core::

    from stso_jax.baselines.env import ProblemEnv, episode_objectives
    from stso_jax.baselines.ppo import make_ppo, mean_policy

    from stso_jax.keys import evaluation_key
    from stso_jax.rollouts import rollout_keys

    env = ProblemEnv(problem, design)
    algo = make_ppo(env, total_timesteps=2**20, num_envs=64, num_steps=problem.n_steps)
    train_state, evaluation = jax.jit(algo.train)(jax.random.key(0))
    # J + P/2 of the deterministic policy on the held-out noise of stso eval (seed 0, stream 0)
    keys = rollout_keys(evaluation_key(0, 0), 1000)
    objective = episode_objectives(env, mean_policy(algo, train_state), keys)

rejax's PPO defaults stay as they are unless passed: among them ``gamma=0.99`` and
``gae_lambda=0.95``, so PPO maximises a discounted return while it is scored on the
undiscounted ``J + P/2`` (``make_ppo(env, ..., gamma=1.0)`` for the undiscounted one).

rejax's algorithms unpack ``(obs, state, reward, done, info)`` from ``env.step`` (gymnax's
convention before 1.0); under gymnax >= 1.0, which returns ``terminated`` and ``truncated``
separately, :func:`make_ppo` hands rejax an adapter that joins them into ``done``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

try:
    from gymnax.environments import environment
    from rejax import PPO
except ImportError as error:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "stso_jax.baselines.ppo needs rejax and gymnax: pip install 'stso_jax[rl]'"
    ) from error

from stso_jax.baselines.env import ProblemEnv


class DoneStep(environment.Environment):
    """``env`` with ``step`` returning ``(obs, state, reward, terminated | truncated, info)``."""

    def __init__(self, env: environment.Environment):
        self.env = env

    def step(self, key, state, action, params=None):
        obs, state, reward, terminated, truncated, info = self.env.step(key, state, action, params)
        return obs, state, reward, jnp.logical_or(terminated, truncated), info

    def reset(self, key, params=None):
        return self.env.reset(key, params)

    @property
    def default_params(self):
        return self.env.default_params

    def action_space(self, params=None):
        return self.env.action_space(params)

    def observation_space(self, params=None):
        return self.env.observation_space(params)

    @property
    def name(self) -> str:
        return self.env.name

    @property
    def num_actions(self) -> int:
        return self.env.num_actions


def for_rejax(env: environment.Environment) -> environment.Environment:
    """``env`` itself if its ``step`` returns five values, else :class:`DoneStep` of it."""
    params = env.default_params
    key = jax.random.key(0)
    _, state = jax.eval_shape(env.reset, key, params)
    action = jax.eval_shape(env.action_space(params).sample, key)
    outputs = jax.eval_shape(env.step, key, state, action, params)
    return env if len(outputs) == 5 else DoneStep(env)


def make_ppo(env: ProblemEnv, params=None, **config) -> PPO:
    """A rejax :class:`PPO` on ``env`` (``params``: its environment parameters, default
    ``env.default_params``); ``config`` goes to ``PPO.create`` (``total_timesteps``,
    ``num_envs``, ``num_steps``, ``learning_rate``, ...)."""
    params = env.default_params if params is None else params
    return PPO.create(env=for_rejax(env), env_params=params, **config)


def mean_policy(algo: PPO, train_state):
    """The deterministic policy ``obs -> action`` of a trained PPO: the mean of its Gaussian,
    clipped to the action box, after the observation normalisation it trained with."""
    low, high = algo.actor.action_range

    def policy(obs):
        if getattr(algo, "normalize_observations", False):
            obs = algo.normalize_obs(train_state.obs_rms_state, obs)
        params = train_state.actor_ts.params
        mean = algo.actor.apply(params, obs[None], method=lambda m, o: m._action_dist(o).mean())
        return jnp.clip(mean[0], low, high)

    return policy
