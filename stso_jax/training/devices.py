"""How many devices to split the rollouts over, decided before JAX's backend starts.

On a CPU-only machine XLA's threading helps little with the small per-step kernels of an SPDE
rollout; one CPU device per core, each running its share of the rollouts, is what uses the
cores (measured: a 2-core heat1d update takes ~36 ms over 2 devices, ~55 ms on one). Machines
with an accelerator plugin are left to JAX (all accelerators, ``TrainConfig.devices`` to pick).
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import pkgutil
import warnings

import jax

from stso_jax.sharding import configure_cpu_devices


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def cpu_only() -> bool:
    """Whether JAX will run on the CPU: ``JAX_PLATFORMS=cpu``, or no accelerator plugin
    (a ``jax_plugins`` module or entry point, or libtpu) is installed."""
    platforms = os.environ.get("JAX_PLATFORMS", "").strip()
    if platforms:
        return all(p.strip() == "cpu" for p in platforms.split(","))
    if importlib.metadata.entry_points(group="jax_plugins"):
        return False
    spec = importlib.util.find_spec("jax_plugins")
    if spec is not None and spec.submodule_search_locations:
        if any(pkgutil.iter_modules(spec.submodule_search_locations)):
            return False
    return importlib.util.find_spec("libtpu") is None


def cpu_device_count(rollouts: int, cores: int | None = None) -> int:
    """The largest device count <= ``cores`` that divides ``rollouts``."""
    cores = available_cores() if cores is None else cores
    return max(n for n in range(1, max(cores, 1) + 1) if rollouts % n == 0)


def rollout_device_count(rollouts: int, devices: int | None = None) -> int:
    """How many devices a run of ``rollouts`` rollouts splits them over: ``devices`` (between 1
    and the devices JAX has), or by default the largest count of the available devices that
    divides ``rollouts`` (all of them across several processes). Starts JAX's backend."""
    available = jax.device_count()
    if devices is not None:
        if not 1 <= devices <= available:
            raise ValueError(
                f"devices must be between 1 and the {available} available device(s), got {devices}"
            )
        return devices
    if jax.process_count() > 1:
        return available
    return cpu_device_count(rollouts, available)


def configure_devices(rollouts: int, devices: int | None = None) -> int | None:
    """On a CPU-only machine, expose ``devices`` CPU devices (default
    :func:`cpu_device_count`) to JAX; call before any JAX operation.

    Returns the count set, or None when nothing was changed: an accelerator is present, or
    the backend already runs (then the devices it has are used).
    """
    if not cpu_only():
        return None
    cores = available_cores()
    if devices is not None and not 1 <= devices <= cores:
        if devices > cores and _backend_running():
            return None  # JAX's devices are set already: rollout_device_count checks those
        raise ValueError(
            f"devices must be between 1 and the {cores} CPU core(s), got {devices} (a resumed "
            "run may take another count: --devices N)"
        )
    n = devices if devices is not None else cpu_device_count(rollouts, cores)
    try:
        return configure_cpu_devices(n)
    except RuntimeError:
        return None


def _backend_running() -> bool:
    """Whether JAX's backend has started (its CPU device count can no longer change): setting
    the count is refused then; otherwise the setting is put back as it was."""
    previous = jax.config.jax_num_cpu_devices
    try:
        jax.config.update("jax_num_cpu_devices", max(previous, 0) + 1)
    except RuntimeError:
        return True
    jax.config.update("jax_num_cpu_devices", previous)
    return False


def use_devices(rollouts: int, devices: int | None = None) -> None:
    """Split ``rollouts`` over as many CPU devices as the command line would
    (:func:`configure_devices`), if JAX's backend has not started yet; warn once if it has
    and uses fewer cores."""
    configure_devices(rollouts, devices)
    if devices is None and cpu_only():
        cores = available_cores()
        wanted = min(cores, rollouts)
        have = rollout_device_count(rollouts, None)
        if have >= wanted:
            return
        if have < cpu_device_count(rollouts, cores):
            _warn_devices_once(
                f"training on {have} CPU device(s) although this machine has {cores} cores: "
                "JAX was started before stso_jax could split the rollouts over them; call "
                "stso_jax.configure_devices(rollouts) before any other JAX operation"
            )
        else:
            _warn_devices_once(
                f"training on {have} CPU device(s) although this machine has {cores} cores: "
                f"rollouts={rollouts} does not split evenly over them; a multiple of "
                f"{cores} uses every core"
            )


_warned_devices = False


def _warn_devices_once(message: str) -> None:
    global _warned_devices
    if _warned_devices:
        return
    _warned_devices = True
    warnings.warn(message, stacklevel=3)
