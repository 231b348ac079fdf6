"""Held-out evaluation: the controlled and the uncontrolled system on the same fresh noise.

:func:`evaluate` is the one call a user needs: the design's held-out state cost, controlled and
uncontrolled on the same noise, and their ratio. Its key is the library's evaluation stream
of the run's seed (:func:`stso_jax.keys.evaluation_key`), never a training key, so
the numbers equal what ``stso train`` and ``stso eval`` report for the same seeds.

Rollout ``r`` of an evaluation with key ``key`` has the key of rollout ``r`` of a batch
(:func:`~stso_jax.rollouts.rollout_keys`) in both systems (common random numbers: the
uncontrolled run sees the very noise the controlled one sees), so results do not depend on
how the rollouts are chunked or spread over devices. The rollouts run in
chunks whose saved states stay under a memory budget; per chunk only reductions leave the
device: per-rollout scalars, the per-time mean and M2 of the state field (combined over chunks
with Chan's update in float64), and the first few trajectories as samples. Memory is therefore
bounded for 2D problems and thousands of rollouts.

Control effort per actuator (``control_effort_per_actuator``): with linear footprint
actuation, ``P_i = sum_n u_{n,i}^2 M_ii dt`` with ``M`` the Gram matrix of the energy
(:func:`~stso_jax.actuation.energy_gram`: the footprints' Gram matrix under white noise, their
Cameron–Martin one under Q-Wiener noise), i.e. the energy actuator ``i`` would spend acting
alone. It is not a partition of ``P = sum_n u_n^T M u_n dt``: overlapping footprints add the
cross terms ``2 u_i u_k M_ik``, which can have either sign. For actuation models without a
footprint (nonlinear, state-dependent forces) it is ``sum_n u_{n,i}^2 dt``.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import math
import pathlib
import warnings
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from stso_jax import _checks
from stso_jax import keys as key_streams
from stso_jax._files import write_bytes
from stso_jax.actuation import FootprintActuation, energy_gram
from stso_jax.problem import Design, Problem
from stso_jax.rollouts import RolloutOptions, keyed_rollouts, rollout_keys
from stso_jax.sharding import rollout_mesh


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

    @property
    def objective(self) -> np.ndarray:
        """``J + P/2`` per rollout, what training minimises (docs/concepts.md §4), ``(R,)``
        float64 (a float32 sum of two costs near its limit would overflow)."""
        return np.asarray(self.state_cost, np.float64) + 0.5 * np.asarray(
            self.control_effort, np.float64
        )


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """What :func:`evaluate` returns and ``DIR/evaluation.npz`` holds.

    Attributes:
        times: the saved times ``(F,)``, from 0 to the horizon.
        controlled, uncontrolled: the two systems on the same noise, each a
            :class:`RolloutStatistics`.
        position: actuator positions of the evaluated design, ``(N, ndim)``.
        width: actuator widths, ``(N,)``.
        actuators: the design's other actuator parameters by name (an actuation of one's own
            may have some; :meth:`~stso_jax.actuation.AbstractActuation.parameters`).
        iteration: the training iteration of the evaluated design when it is a run's (the
            run directory's ``evaluation.npz``: which checkpoint it belongs to); None if not
            known.
    """

    times: np.ndarray
    controlled: RolloutStatistics
    uncontrolled: RolloutStatistics
    position: np.ndarray
    width: np.ndarray
    actuators: dict = dataclasses.field(default_factory=dict)
    iteration: int | None = None

    @property
    def n_rollouts(self) -> int:
        return int(self.controlled.state_cost.shape[0])

    @property
    def ratio(self) -> float:
        """Mean controlled over mean uncontrolled state cost on the same noise."""
        with np.errstate(divide="ignore", invalid="ignore"):  # an uncontrolled cost of 0
            return float(
                np.float64(_mean(self.controlled.state_cost)) / _mean(self.uncontrolled.state_cost)
            )

    @property
    def finite(self) -> bool:
        """Whether every rollout's state cost and control effort is finite."""
        return all(
            bool(np.all(np.isfinite(getattr(system, name))))
            for system in (self.controlled, self.uncontrolled)
            for name in ("state_cost", "control_effort")
        )

    def summary(self) -> dict:
        """Scalars and short lists for ``summary.json``."""
        c, u = self.controlled, self.uncontrolled
        return {
            "state_cost_controlled_mean": _mean(c.state_cost),
            "state_cost_controlled_std": _std(c.state_cost),
            "state_cost_uncontrolled_mean": _mean(u.state_cost),
            "state_cost_uncontrolled_std": _std(u.state_cost),
            "state_cost_ratio": self.ratio,
            "control_effort_mean": _mean(c.control_effort),
            "control_effort_std": _std(c.control_effort),
            "objective_controlled_mean": _mean(c.objective),
            "objective_controlled_std": _std(c.objective),
            "control_effort_per_actuator": np.mean(c.effort_per_actuator, axis=0).tolist(),
            "actuator_positions": self.position.tolist(),
            "actuator_widths": self.width.tolist(),
            **{f"actuator_{name}": np.asarray(v).tolist() for name, v in self.actuators.items()},
            "eval_rollouts": self.n_rollouts,
        }

    def save(self, path) -> None:
        """Write as a compressed ``.npz``, atomically (a failed write leaves no file)."""
        arrays = {"times": self.times, "position": self.position, "width": self.width}
        arrays.update({f"actuator.{name}": value for name, value in self.actuators.items()})
        if self.iteration is not None:
            arrays["iteration"] = np.asarray(self.iteration, np.int64)
        for name in ("controlled", "uncontrolled"):
            for field in dataclasses.fields(RolloutStatistics):
                arrays[f"{name}.{field.name}"] = getattr(getattr(self, name), field.name)
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)
        write_bytes(path, buffer.getvalue())

    @classmethod
    def load(cls, path) -> Evaluation:
        """Read a file written by :meth:`save`; ``ValueError`` if it is not one."""
        try:
            return cls._load(path)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as error:
            raise ValueError(f"{path} is not a readable evaluation: {error}") from None

    @classmethod
    def _load(cls, path) -> Evaluation:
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
            actuators = {
                name.removeprefix("actuator."): data[name]
                for name in data.files
                if name.startswith("actuator.")
            }
            return cls(
                data["times"],
                position=data["position"],
                width=data["width"],
                actuators=actuators,
                iteration=int(data["iteration"]) if "iteration" in data.files else None,
                **systems,
            )


def _mean(values: np.ndarray) -> float:
    """The mean of per-rollout float32 numbers, summed in float64 (a cost near 1e20, which
    float32 holds, would overflow in a float32 sum of squares)."""
    return float(np.mean(np.asarray(values, np.float64)))


def _std(values: np.ndarray) -> float:
    return float(np.std(np.asarray(values, np.float64)))


def evaluate(
    problem: Problem,
    design: Design,
    *,
    rollouts: int = 1000,
    seed: int = 0,
    eval_seed: int = 0,
    key: jax.Array | None = None,
    devices=None,
    n_samples: int | None = None,
    max_frames: int = 200,
    chunk_bytes: int = 64 * 2**20,
    progress: bool = False,
) -> Evaluation:
    """Controlled and uncontrolled statistics of ``design`` over ``rollouts`` held-out rollouts.

    Example::

        evaluation = stso.evaluate(problem, result.design, rollouts=1000, seed=0)
        print(evaluation.ratio, evaluation.summary()["state_cost_controlled_mean"])

    Args:
        problem: the problem.
        design: the design to evaluate (concrete).
        rollouts: R (>= 1).
        seed: the seed of the run the design comes from (``TrainConfig.seed``): the noise is
            that seed's evaluation stream, disjoint from all of its training keys.
        eval_seed: which evaluation stream of that seed (``stso eval --seed``; 0 is the one
            ``stso train`` evaluates on).
        key: an explicit evaluation key instead of ``(seed, eval_seed)`` (which must then be
            left at their defaults).
        devices: a device count or devices (:func:`~stso_jax.sharding.rollout_mesh`; None:
            all); each chunk of rollouts is split over them (the last one padded).
        n_samples: trajectories kept whole (>= 0; default 4; at most R, and at most one
            chunk's rollouts: fewer than asked for, if given, with a warning).
        max_frames: at most this many saved times after t = 0 (>= 1): states are saved every
            ``s`` steps, ``s`` the smallest divisor of the step count that keeps within it.
        chunk_bytes: budget for the saved states of one chunk (> 0).
        progress: show a progress bar over the chunks.
    """
    _checks.positive_int("rollouts", rollouts)
    _checks.run_seed("seed", seed)
    _checks.eval_seed("eval_seed", eval_seed)
    asked = n_samples is not None
    n_samples = _checks.positive_int("n_samples", 4 if n_samples is None else n_samples, minimum=0)
    _checks.positive_int("max_frames", max_frames)
    _checks.positive_int("chunk_bytes", chunk_bytes)
    if key is not None and (seed, eval_seed) != (0, 0):
        raise ValueError(
            f"key replaces seed and eval_seed, which would be ignored (seed={seed}, "
            f"eval_seed={eval_seed}): pass one or the other"
        )
    problem.check_design(jax.device_get(design))
    if key is None:
        key = key_streams.evaluation_key(seed, eval_seed)
    n_steps = problem.n_steps
    save_every = next(
        s for s in range(1, n_steps + 1) if n_steps % s == 0 and n_steps // s <= max_frames
    )
    n_frames = n_steps // save_every + 1
    itemsize = jnp.dtype(jnp.result_type(float)).itemsize
    per_rollout = 3 * n_frames * math.prod(problem.spde.state_shape) * itemsize
    chunk = min(rollouts, max(1, chunk_bytes // per_rollout))
    mesh = rollout_mesh(devices)
    chunk = max(mesh.size, chunk // mesh.size * mesh.size)
    n_chunks = -(-rollouts // chunk)
    if asked and min(n_samples, rollouts) > chunk:
        warnings.warn(
            f"n_samples={n_samples}: {chunk} trajectories kept whole, what one chunk of "
            f"rollouts holds under chunk_bytes={chunk_bytes} ({per_rollout} bytes of saved "
            "states per rollout); raise chunk_bytes to keep more",
            stacklevel=2,
        )
    n_samples = min(n_samples, rollouts, chunk)
    run_chunk = _chunk_function(problem, save_every, n_samples, mesh)
    all_keys = rollout_keys(key, n_chunks * chunk)

    bar = tqdm(
        total=2 * n_chunks, desc=f"{problem.name}: evaluating", disable=not progress, leave=False
    )
    systems = {}
    try:
        for controlled in (True, False):
            parts = []
            for c in range(n_chunks):
                index = jnp.arange(c * chunk, (c + 1) * chunk)
                mask = (index < rollouts).astype(jnp.result_type(float))
                chunk_keys = all_keys[c * chunk : (c + 1) * chunk]
                # block on every device's share before the next dispatch (see Trainer.fit)
                out = jax.block_until_ready(run_chunk(design, chunk_keys, mask, controlled))
                parts.append(jax.device_get(out))
                bar.update(1)
            systems["controlled" if controlled else "uncontrolled"] = _combine(parts, rollouts)
    finally:
        bar.close()
    times = np.arange(n_frames) * save_every * problem.dt
    actuators = {k: np.asarray(v) for k, v in jax.device_get(design["actuators"]).items()}
    return Evaluation(
        times,
        position=actuators.pop("position"),
        width=actuators.pop("width"),
        actuators=actuators,
        **systems,
    )


@functools.lru_cache(maxsize=8)
def _chunk_function(problem: Problem, save_every: int, n_samples: int, mesh):
    """The jitted chunk program, cached so repeated evaluations of one problem (periodic, or
    several seeds) compile once."""
    actuation, dt = problem.actuation, problem.dt

    def run(design, keys, mask, controlled):
        options = RolloutOptions(save_every=save_every, controlled=controlled)
        traj = keyed_rollouts(problem, design, keys, mesh=mesh, options=options)
        if isinstance(actuation, FootprintActuation):
            footprints = actuation.footprints(design["actuators"])
            covariance = problem.spde.noise_covariance
            diagonal = jnp.diagonal(energy_gram(footprints, problem.grid.dV, covariance))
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
        with np.errstate(invalid="ignore", over="ignore"):  # a non-finite part: NaN, reported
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
