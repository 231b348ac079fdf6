"""Rollouts sharded over devices with JAX's own machinery (a 1D ``Mesh`` + ``shard_map``).

The rollout axis is the only axis that grows with a run, and rollouts are independent until the
loss couples them through the Gibbs weights. So the engine splits the key into one key per
rollout *before* sharding (rollout ``r`` sees the same noise on 1, 2 or 4 devices), runs each
device's share of rollouts with ``vmap`` inside ``shard_map``, and returns per-rollout scalars
sharded along the mesh axis; the loss (log-sum-exp over *all* rollouts) and the gradient
reduction are then ordinary ``jit`` code over those ``(R,)`` arrays, and the design and
optimizer state stay replicated.

On a CPU, XLA's threading helps little with the small per-step kernels of an SPDE rollout;
splitting the rollouts over one host device per core (:func:`configure_cpu_devices`) is what
uses all cores.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import jax
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from stso_jax import _checks

AXIS = "rollouts"


def configure_cpu_devices(n: int | None = None) -> int:
    """Expose ``n`` CPU devices (default: one per core) to JAX; call before any JAX operation.

    Returns the number requested. Raises ``RuntimeError`` (from JAX) once a backend is running.
    """
    n = os.cpu_count() or 1 if n is None else _checks.positive_int("n_devices", n)
    jax.config.update("jax_num_cpu_devices", n)
    return n


def rollout_mesh(devices: int | Sequence[jax.Device] | None = None) -> Mesh:
    """A 1D mesh with axis ``"rollouts"``.

    Args:
        devices: None for every device (``jax.devices()``, across processes), a count of the
            first devices to use, or explicit devices.
    """
    available = jax.devices()
    if devices is None:
        chosen = available
    elif isinstance(devices, int) and not isinstance(devices, bool):
        if not 1 <= devices <= len(available):
            raise ValueError(
                f"devices must be between 1 and the {len(available)} available device(s), "
                f"got {devices}"
            )
        chosen = available[:devices]
    else:
        chosen = list(devices)
        if not chosen:
            raise ValueError("devices must not be empty")
    return Mesh(np.asarray(chosen), (AXIS,))


def check_divisible(n_rollouts: int, mesh: Mesh | None) -> None:
    """``ValueError`` unless ``n_rollouts`` divides evenly over the mesh."""
    size = 1 if mesh is None else mesh.size
    if n_rollouts % size:
        raise ValueError(
            f"rollouts must be a multiple of the number of devices ({size}), got {n_rollouts}"
        )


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
