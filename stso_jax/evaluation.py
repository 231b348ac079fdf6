"""Held-out evaluation: the controlled and the uncontrolled system on the same fresh noise.

Rollout ``r`` of an evaluation with key ``key`` uses ``fold_in(key, r)`` in both systems (common
random numbers: the uncontrolled run sees the very noise the controlled one sees), so results
do not depend on how the rollouts are chunked or spread over devices. The rollouts run in
chunks whose saved states stay under a memory budget; per chunk only reductions leave the
device: per-rollout scalars, the per-time mean and M2 of the state field (combined over chunks
with Chan's update in float64), and the first few trajectories as samples. Memory is therefore
bounded for 2D problems and thousands of rollouts.

Control effort per actuator (``control_effort_per_actuator``): with linear footprint
actuation, ``P_i = sum_n u_{n,i}^2 M_ii dt`` with ``M`` the Gram matrix
(:func:`~stso_jax.actuation.gram_matrix`), i.e. the energy actuator ``i`` would spend acting
alone. It is not a partition of ``P = sum_n u_n^T M u_n dt``: overlapping footprints add the
cross terms ``2 u_i u_k M_ik``, which can have either sign. For actuation models without a
footprint (nonlinear, state-dependent forces) it is ``sum_n u_{n,i}^2 dt``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax import _checks
from stso_jax.actuation import FootprintActuation, gram_matrix
from stso_jax.problem import Design, Problem
from stso_jax.rollout import rollout
from stso_jax.sharding import rollout_mesh, shard_rollouts


@dataclasses.dataclass(frozen=True)
class RolloutStatistics:
    """One system over ``R`` held-out rollouts (NumPy arrays; ``F`` saved frames, ``S``
    samples, ``K`` steps, ``N`` actuators, state shape ``(C, *grid)``).

    Attributes:
        state_cost: ``J`` per rollout, ``(R,)``.
        control_effort: ``P`` per rollout, ``(R,)``.
        effort_per_actuator: ``P_i`` per rollout (module docstring), ``(R, N)``.
        state_mean: mean state over rollouts at each saved time, ``(F, C, *grid)``.
        state_std: population standard deviation over rollouts, ``(F, C, *grid)``.
        samples: the states of the first ``S`` rollouts, ``(S, F, C, *grid)``.
        sample_controls: their controls ``u_n``, ``(S, K, N)``.
    """

    state_cost: np.ndarray
    control_effort: np.ndarray
    effort_per_actuator: np.ndarray
    state_mean: np.ndarray
    state_std: np.ndarray
    samples: np.ndarray
    sample_controls: np.ndarray


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """What :func:`evaluate` returns and ``DIR/evaluation.npz`` holds.

    Attributes:
        times: the saved times ``(F,)``, from 0 to the horizon.
        controlled, uncontrolled: the two systems on the same noise.
        position: actuator positions of the evaluated design, ``(N, ndim)``.
        width: actuator widths, ``(N,)``.
    """

    times: np.ndarray
    controlled: RolloutStatistics
    uncontrolled: RolloutStatistics
    position: np.ndarray
    width: np.ndarray

    @property
    def n_rollouts(self) -> int:
        return int(self.controlled.state_cost.shape[0])

    def summary(self) -> dict:
        """Scalars and short lists for ``summary.json``."""
        c, u = self.controlled, self.uncontrolled
        return {
            "state_cost_controlled_mean": float(np.mean(c.state_cost)),
            "state_cost_controlled_std": float(np.std(c.state_cost)),
            "state_cost_uncontrolled_mean": float(np.mean(u.state_cost)),
            "state_cost_uncontrolled_std": float(np.std(u.state_cost)),
            "state_cost_ratio": float(np.mean(c.state_cost) / np.mean(u.state_cost)),
            "control_effort_mean": float(np.mean(c.control_effort)),
            "control_effort_std": float(np.std(c.control_effort)),
            "control_effort_per_actuator": np.mean(c.effort_per_actuator, axis=0).tolist(),
            "actuator_positions": self.position.tolist(),
            "actuator_widths": self.width.tolist(),
            "eval_rollouts": self.n_rollouts,
        }

    def save(self, path) -> None:
        arrays = {"times": self.times, "position": self.position, "width": self.width}
        for name in ("controlled", "uncontrolled"):
            for field in dataclasses.fields(RolloutStatistics):
                arrays[f"{name}.{field.name}"] = getattr(getattr(self, name), field.name)
        np.savez_compressed(pathlib.Path(path), **arrays)

    @classmethod
    def load(cls, path) -> Evaluation:
        with np.load(pathlib.Path(path)) as data:
            systems = {
                name: RolloutStatistics(
                    **{
                        f.name: data[f"{name}.{f.name}"]
                        for f in dataclasses.fields(RolloutStatistics)
                    }
                )
                for name in ("controlled", "uncontrolled")
            }
            return cls(data["times"], position=data["position"], width=data["width"], **systems)


def evaluate(
    problem: Problem,
    design: Design,
    key: jax.Array,
    n_rollouts: int = 1000,
    *,
    devices=None,
    n_samples: int = 4,
    max_frames: int = 200,
    chunk_bytes: int = 64 * 2**20,
) -> Evaluation:
    """Controlled and uncontrolled statistics of ``design`` over ``n_rollouts`` rollouts.

    Args:
        problem: the problem.
        design: the design to evaluate (concrete).
        key: evaluation key (:func:`~stso_jax.training.keys.evaluation_key`), never a training
            key.
        n_rollouts: R (>= 1).
        devices: as :func:`~stso_jax.sharding.rollout_mesh`; each chunk is split over them.
        n_samples: trajectories kept whole (>= 0; at most R).
        max_frames: at most this many saved times after t = 0 (>= 1): states are saved every
            ``s`` steps, ``s`` the smallest divisor of the step count that keeps within it.
        chunk_bytes: budget for the saved states of one chunk (> 0).
    """
    _checks.positive_int("n_rollouts", n_rollouts)
    _checks.positive_int("n_samples", n_samples, minimum=0)
    _checks.positive_int("max_frames", max_frames)
    _checks.positive_int("chunk_bytes", chunk_bytes)
    problem.check_design(jax.device_get(design))
    n_steps = problem.n_steps
    save_every = next(
        s for s in range(1, n_steps + 1) if n_steps % s == 0 and n_steps // s <= max_frames
    )
    n_frames = n_steps // save_every + 1
    mesh = rollout_mesh(devices)
    itemsize = jnp.dtype(jnp.result_type(float)).itemsize
    per_rollout = 3 * n_frames * math.prod(problem.spde.state_shape) * itemsize
    chunk = min(n_rollouts, max(1, chunk_bytes // per_rollout))
    chunk = max(mesh.size, chunk // mesh.size * mesh.size)
    n_chunks = -(-n_rollouts // chunk)
    n_samples = min(n_samples, n_rollouts, chunk)
    run_chunk = _chunk_function(problem, save_every, n_samples, mesh)

    systems = {}
    for controlled in (True, False):
        parts = []
        for c in range(n_chunks):
            index = jnp.arange(c * chunk, (c + 1) * chunk)
            keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(index)
            mask = (index < n_rollouts).astype(jnp.result_type(float))
            # block on every device's share before the next dispatch (see Trainer.fit)
            chunk_out = jax.block_until_ready(run_chunk(design, keys, mask, controlled))
            parts.append(jax.device_get(chunk_out))
        systems["controlled" if controlled else "uncontrolled"] = _combine(parts, n_rollouts)
    times = np.arange(n_frames) * save_every * problem.dt
    actuators = jax.device_get(design["actuators"])
    return Evaluation(
        times,
        position=np.asarray(actuators["position"]),
        width=np.asarray(actuators["width"]),
        **systems,
    )


@functools.lru_cache(maxsize=8)
def _chunk_function(problem: Problem, save_every: int, n_samples: int, mesh):
    """The jitted chunk program, cached so repeated evaluations of one problem (periodic, or
    several seeds) compile once."""
    actuation, dt = problem.actuation, problem.dt

    def run(design, keys, mask, controlled):
        def local(design, keys):
            return jax.vmap(
                lambda k: rollout(problem, design, k, save_every=save_every, controlled=controlled)
            )(keys)

        traj = local(design, keys) if mesh.size == 1 else shard_rollouts(local, mesh)(design, keys)
        if isinstance(actuation, FootprintActuation):
            footprints = actuation.footprints(design["actuators"])
            diagonal = jnp.diagonal(gram_matrix(footprints, problem.grid.dV))
        else:
            diagonal = jnp.ones((actuation.n_actuators,))
        per_actuator = jnp.sum(traj.controls**2, axis=1) * diagonal * dt
        states = traj.states
        count = jnp.sum(mask)
        mean = jnp.tensordot(mask, states, axes=1) / count
        m2 = jnp.tensordot(mask, (states - mean) ** 2, axes=1)
        return {
            "state_cost": traj.state_cost,
            "control_effort": traj.energy_term,
            "effort_per_actuator": per_actuator,
            "count": count,
            "mean": mean,
            "m2": m2,
            "samples": states[:n_samples],
            "sample_controls": traj.controls[:n_samples],
        }

    return jax.jit(run, static_argnums=3)


def _combine(parts: list[dict], n_rollouts: int) -> RolloutStatistics:
    """Concatenate per-rollout values (dropping padding) and merge the moments (Chan et al.)."""
    count, mean, m2 = 0.0, 0.0, 0.0
    for part in parts:
        n_b = float(part["count"])
        mean_b = np.asarray(part["mean"], np.float64)
        m2_b = np.asarray(part["m2"], np.float64)
        total = count + n_b
        delta = mean_b - mean
        mean = mean + delta * (n_b / total)
        m2 = m2 + m2_b + delta**2 * (count * n_b / total)
        count = total

    def joined(name):
        return np.concatenate([np.asarray(p[name]) for p in parts])[:n_rollouts]

    return RolloutStatistics(
        state_cost=joined("state_cost"),
        control_effort=joined("control_effort"),
        effort_per_actuator=joined("effort_per_actuator"),
        state_mean=mean,
        state_std=np.sqrt(m2 / count),
        samples=np.asarray(parts[0]["samples"]),
        sample_controls=np.asarray(parts[0]["sample_controls"]),
    )
