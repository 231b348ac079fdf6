"""A gymnax environment view of a problem, so JAX RL libraries (rejax, purejaxrl) train on it.

One episode is one rollout of :func:`stso_jax.rollouts.rollout` with the actuators held fixed:

* ``reset(key)`` splits ``key`` into ``(key_init, key_noise)`` exactly as a rollout does and
  returns ``X_0 = spde.initial_state(key_init)``;
* ``step(key, state, action)`` at step ``n`` applies ``u_n = action_scale * clip(action)``
  (``action_scale`` defaults to the actuation's gain, so an action is what the library's
  policy networks output), draws ``dW_n`` from ``(key_noise, n)`` (the rollout's noise, in the
  rollout's coordinates, modal where it steps modally, coloured where the SPDE's noise is; the
  step's own ``key`` is not used), and returns the next observation and the reward

      r_n = -(running(t_{n+1}, X_{n+1}) + |Phi_n|_Q^2 dV / 2) dt - [n = K - 1] terminal(X_K),

  with ``|Phi|_Q = |Phi|`` under white noise and ``|Q^{-1/2} Phi|`` under Q-Wiener noise (the
  control's energy as the rollout's ``P`` counts it);

  so that an episode's return is ``-(J + P/2)`` of the same rollout, to rounding, as long as
  no action is clipped (the rollout's policies are not bounded; ``info["clipped"]`` says
  whether a step's action was: a feedback that needs larger actions, e.g. eb1d's LQR, needs
  a larger ``action_bound``);
* the episode ends (``terminated``, and at ``max_steps_in_episode = K`` also truncated) after
  ``K = problem.n_steps`` steps; gymnax's ``step`` then resets with its own key.

Observations are the state flattened to ``(C * prod(grid),)`` (what rejax's MLP actors take),
with ``t_n / T`` appended unless ``observe_time=False`` (the optimal feedback of a finite
horizon is time-varying: without the time the observation is not Markov). Environment
parameters hold the actuators, so ``vmap`` over params compares placements: ``in_axes=
ProblemEnvParams(actuators=0, max_steps_in_episode=None)`` (the episode length is one
number for all). Actuators are taken where they are given, off the grid's nodes too (a
trained design's sit on nodes). gymnax is an optional dependency of this module only (``pip install
'stso_jax[rl]'``); both its step conventions work, ``(obs, state, reward, done, info)`` before
1.0 and ``(obs, state, reward, terminated, truncated, info)`` from 1.0 on.
"""

from __future__ import annotations

import math

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

try:
    from gymnax.environments import environment, spaces
except ImportError as error:  # pragma: no cover - exercised only without the extra
    raise ImportError("stso_jax.baselines.env needs gymnax: pip install 'stso_jax[rl]'") from error

from stso_jax import _checks
from stso_jax.coloured_noise import noise_model
from stso_jax.noise import key_words
from stso_jax.problem import Problem
from stso_jax.rollouts import state_coordinates


@flax.struct.dataclass
class ProblemEnvState(environment.EnvState):
    """One episode's state: the step count ``time`` (gymnax's), the rollout's carry (the state,
    or its modal coefficients) and its noise key (two uint32 words)."""

    carry: jax.Array
    key_noise: jax.Array


@flax.struct.dataclass
class ProblemEnvParams:
    """The actuators ``{"position", "width"}`` and the episode length ``K``."""

    actuators: dict
    max_steps_in_episode: int


class ProblemEnv(environment.Environment):
    """The gymnax view of ``problem`` with fixed actuators (module docstring).

    Args:
        problem: any :class:`~stso_jax.problem.Problem`.
        actuators: ``{"position", "width"}``, a design holding them under ``"actuators"``, or
            positions ``(N, ndim)`` (widths then the actuation's initial width).
        action_scale: ``u = action_scale * action`` (> 0); default the actuation's gain.
        action_bound: actions are clipped to ``[-action_bound, action_bound]`` (> 0), the
            action space's box; ``info["clipped"]`` of a step says whether its action was.
        observe_time: append ``t / T`` to the observation (default).
    """

    def __init__(
        self,
        problem: Problem,
        actuators,
        *,
        action_scale: float | None = None,
        action_bound: float = 5.0,
        observe_time: bool = True,
    ):
        if not isinstance(problem, Problem):
            raise ValueError(f"problem must be a stso_jax.Problem, got {type(problem).__name__}")
        actuation = problem.actuation
        if isinstance(actuators, dict) and "actuators" in actuators:
            actuators = actuators["actuators"]
        if not isinstance(actuators, dict):
            position = np.asarray(actuators, dtype=np.float64)
            actuators = {"position": position, "width": np.full(len(position), actuation.width)}
        actuators = jax.device_get(actuators)
        actuation.check_params(actuators)
        scale = actuation.gain if action_scale is None else action_scale
        self.action_scale = float(_checks.positive("action_scale", scale))
        self.action_bound = float(_checks.positive("action_bound", action_bound))
        self.observe_time = _checks.flag("observe_time", observe_time)
        self.problem = problem
        self.actuators = {k: np.asarray(v) for k, v in actuators.items()}
        self.coords = state_coordinates(problem)
        self.noise_law = noise_model(problem.spde, self.coords.noise_shape, modal=self.coords.modal)
        self.obs_size = math.prod(problem.spde.state_shape) + int(observe_time)

    @property
    def default_params(self) -> ProblemEnvParams:
        dtype = jnp.result_type(float)
        actuators = {k: jnp.asarray(v, dtype) for k, v in self.actuators.items()}
        return ProblemEnvParams(actuators=actuators, max_steps_in_episode=self.problem.n_steps)

    def _observation(self, x, time):
        obs = jnp.ravel(x)
        if self.observe_time:
            tau = jnp.asarray(time, obs.dtype) / self.problem.n_steps
            obs = jnp.concatenate([obs, tau[None]])
        return obs

    def reset_env(self, key, params):
        key_init, key_noise = jax.random.split(key)
        x0 = self.problem.spde.initial_state(key_init)
        state = ProblemEnvState(
            time=jnp.zeros((), jnp.int32),
            carry=self.coords.encode(x0),
            key_noise=key_words(key_noise),
        )
        return self._observation(x0, 0), state

    def step_env(self, key, state, action, params):
        del key  # the noise is the rollout's: a function of (key_noise, step)
        problem, coords = self.problem, self.coords
        dt, dV = problem.dt, problem.grid.dV
        n, z = state.time, state.carry
        t = n * dt
        x = coords.decode(z)
        dtype = x.dtype
        action = jnp.asarray(action, dtype)
        clipped = jnp.any(jnp.abs(action) > self.action_bound)
        action = jnp.clip(action, -self.action_bound, self.action_bound)
        u = self.action_scale * jnp.reshape(action, (problem.actuation.n_actuators,))
        phi = coords.force(coords.prepare(params.actuators), u, x).astype(dtype)
        dw = self.noise_law.increment(state.key_noise, n, dt, dV, dtype)
        kick = self.noise_law.kick(dw)
        z_next = coords.advance(z, t, dt * phi + kick / math.sqrt(problem.rho))
        x_next = coords.decode(z_next)
        last = n + 1 >= problem.n_steps
        energy = jnp.sum(self.noise_law.cameron_martin(phi) ** 2) * dV
        cost = problem.cost.running(t + dt, x_next) * dt + 0.5 * energy * dt
        cost = cost + jnp.where(last, problem.cost.terminal(x_next), 0.0)
        state = ProblemEnvState(time=n + 1, carry=z_next, key_noise=state.key_noise)
        obs = self._observation(x_next, n + 1)
        return obs, state, -cost, last, {"clipped": clipped}

    def get_obs(self, state, params=None, key=None):
        return self._observation(self.coords.decode(state.carry), state.time)

    def is_terminal(self, state, params):
        return state.time >= self.problem.n_steps

    def is_terminated(self, state, params):
        return self.is_terminal(state, params)

    @property
    def name(self) -> str:
        return f"stso-{self.problem.name}"

    @property
    def num_actions(self) -> int:
        return self.problem.actuation.n_actuators

    def action_space(self, params=None):
        n = self.problem.actuation.n_actuators
        bound = self.action_bound
        return spaces.Box(-bound, bound, (n,), jnp.result_type(float))

    def observation_space(self, params=None):
        return spaces.Box(-jnp.inf, jnp.inf, (self.obs_size,), jnp.result_type(float))


def episode_objectives(env: ProblemEnv, policy, keys: jax.Array, params=None) -> jax.Array:
    """``J + P/2`` (minus the return) of one episode per key under ``policy(obs) -> action``,
    ``(len(keys),)``. Episode ``r`` from ``reset(keys[r])`` sees the noise of
    ``rollout(problem, design, keys[r])``, so a policy trained on the environment and a
    library design compare on the same held-out noise (to rounding where no action is
    clipped to ``env.action_bound``)."""
    return episode_statistics(env, policy, keys, params)[0]


def episode_statistics(
    env: ProblemEnv, policy, keys: jax.Array, params=None
) -> tuple[jax.Array, jax.Array]:
    """``(J + P/2, clipped)`` of one episode per key, as :func:`episode_objectives`, with
    ``clipped`` the fraction of the episode's steps whose action the environment clipped
    (``(len(keys),)`` each): where it is not 0, the episode is not the library's rollout of
    the same policy, and a policy that needs larger actions needs a larger ``action_bound``."""
    params = env.default_params if params is None else params

    def episode(key):
        obs, state = env.reset_env(key, params)

        def step(carry, _):
            obs, state, total, clipped = carry
            obs, state, reward, _, info = env.step_env(key, state, policy(obs), params)
            return (obs, state, total + reward, clipped + info["clipped"]), None

        zero = jnp.zeros((), obs.dtype)
        carry = (obs, state, zero, jnp.zeros((), jnp.int32))
        (_, _, total, clipped), _ = jax.lax.scan(step, carry, None, env.problem.n_steps)
        return -total, clipped / env.problem.n_steps

    return jax.vmap(episode)(keys)
