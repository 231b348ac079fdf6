"""Rollouts sharded over devices and hosts with JAX's own machinery (a 1D ``Mesh`` + ``shard_map``).

The rollout axis is the only axis that grows with a run, and rollouts are independent until the
loss couples them through the Gibbs weights. So the engine splits the key into one key per
rollout *before* sharding (rollout ``r`` sees the same noise on 1, 2 or 4 devices), runs each
device's share of rollouts with ``vmap`` inside ``shard_map``, and returns per-rollout scalars
sharded along the mesh axis; the loss (log-sum-exp over *all* rollouts) and the gradient
reduction are then ordinary ``jit`` code over those ``(R,)`` arrays, for which XLA inserts the
cross-device (and cross-process) reductions, and the design and optimizer state stay replicated.

Several hosts (multi-controller JAX): every process runs the same script, calling
``jax.distributed.initialize(coordinator_address, num_processes, process_id)`` before any other
JAX call (on CPUs the cross-process collectives are gloo's, JAX's default
``jax_cpu_collectives_implementation``). ``jax.devices()`` then lists the devices of every
process, :func:`rollout_mesh` spans them, and the jitted update (replicated in- and output
shardings, :func:`replicated`) runs each process's share of the rollouts on its own devices.
Its outputs are fully replicated, so every process can read metrics and the design.
See ``docs/scaling.md`` and ``examples/multihost.py``.

On a CPU, XLA's threading helps little with the small per-step kernels of an SPDE rollout;
splitting the rollouts over one host device per core (:func:`configure_cpu_devices`) is what
uses all cores.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from stso_jax import _checks

AXIS = "rollouts"


def configure_cpu_devices(n: int) -> int:
    """Expose ``n`` CPU devices to JAX; call before any JAX operation.

    Returns ``n``. Raises ``RuntimeError`` (from JAX) once a backend is running.
    """
    n = _checks.positive_int("n_devices", n)
    jax.config.update("jax_num_cpu_devices", n)
    return n


def rollout_mesh(devices: int | Sequence[jax.Device] | None = None) -> Mesh:
    """A 1D mesh with axis ``"rollouts"``.

    Args:
        devices: None for every device (``jax.devices()``, across processes); a count ``n``
            of devices, taken as the first ``n / P`` local devices of each of the ``P``
            processes (the first ``n`` devices when ``P = 1``); or explicit, distinct devices
            (a sequence or an array, e.g. another mesh's ``devices``).
    Raises:
        ValueError: a count below 1, above the available devices, or not a multiple of the
            number of processes; an empty or repeating device list.
    """
    available = jax.devices()
    if devices is None:
        chosen = available
    elif isinstance(devices, numbers.Integral) and not isinstance(devices, bool):
        chosen = _first_devices_per_process(int(devices), available)
    elif isinstance(devices, (Sequence, np.ndarray)) and not isinstance(devices, str):
        chosen = list(np.asarray(devices, dtype=object).ravel())
        if not chosen:
            raise ValueError("devices must not be empty")
        if not all(isinstance(d, jax.Device) for d in chosen) or len(set(chosen)) < len(chosen):
            raise ValueError(f"devices must be distinct jax devices, got {devices!r}")
    else:
        raise ValueError(
            f"devices must be None, a device count or a sequence of jax devices, got {devices!r}"
        )
    return Mesh(np.asarray(chosen), (AXIS,))


def _first_devices_per_process(n: int, available: list[jax.Device]) -> list[jax.Device]:
    if not 1 <= n <= len(available):
        raise ValueError(
            f"devices must be between 1 and the {len(available)} available device(s), got {n}"
        )
    by_process: dict[int, list[jax.Device]] = {}
    for device in available:
        by_process.setdefault(device.process_index, []).append(device)
    n_processes = len(by_process)
    if n % n_processes:
        raise ValueError(
            f"devices must be a multiple of the number of processes ({n_processes}), got {n}"
        )
    per_process = n // n_processes
    if per_process > min(len(local) for local in by_process.values()):
        raise ValueError(
            f"devices={n} needs {per_process} devices on each of the {n_processes} processes, "
            f"but one has only {min(len(local) for local in by_process.values())}"
        )
    return [d for process in sorted(by_process) for d in by_process[process][:per_process]]


def check_divisible(n_rollouts: int, mesh: Mesh | None) -> None:
    """``ValueError`` naming ``n_rollouts`` unless it divides evenly over the mesh."""
    _checks.split_over_devices(n_rollouts, 1 if mesh is None else mesh.size, "n_rollouts")


def replicated(mesh: Mesh) -> NamedSharding:
    """The sharding of a value held whole on every device of ``mesh`` (design, optimizer state,
    keys, metrics). As a ``jit`` in/out sharding it also turns process-local inputs (equal on
    every process) into global arrays when the mesh spans processes."""
    return NamedSharding(mesh, PartitionSpec())


def shard_rollouts(fn, mesh: Mesh):
    """``shard_map`` of ``fn(design, keys) -> pytree with leading rollout axis``.

    ``design`` is replicated, ``keys`` and the output are split along the rollout axis.
    ``check_vma=False``: deterministic parts of a rollout (an initial state that ignores its
    key) are not "varying" over the mesh, which the checker would reject inside ``scan``; the
    gradients with respect to the replicated design are reduced over devices either way.
    """
    spec = PartitionSpec(AXIS)
    return jax.shard_map(
        fn, mesh=mesh, in_specs=(PartitionSpec(), spec), out_specs=spec, check_vma=False
    )
