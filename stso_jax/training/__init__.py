"""Training: a pure jitted core, an impure outer loop, and runs in directories.

* :mod:`~stso_jax.training.core` — ``make_train -> (init_fn, step_fn)``, the pure core;
* :mod:`~stso_jax.training.trainer` — :class:`Trainer`, the outer loop (progress, history,
  validation, checkpoints, the guard against non-finite updates, interrupts);
* :mod:`~stso_jax.training.starts` — the screening of initial designs (``starts``);
* :mod:`~stso_jax.training.checkpoints` — orbax checkpoints, the latest few and the best;
* :mod:`~stso_jax.training.run_config` — :class:`RunConfig`, what a run's ``config.json`` holds;
* :mod:`~stso_jax.training.run_dir` — the run directory: its files, its lock, atomic writes;
* :mod:`~stso_jax.training.fingerprint` — what tells a later session it has the run's problem
  and configs (and which fields a resume may change); :mod:`~stso_jax.training.behaviour`,
  the probe that tells an edit of a problem file that changes the problem from one that does
  not;
* :mod:`~stso_jax.training.signals` — SIGINT, SIGTERM and SIGHUP as requests to stop;
* :mod:`~stso_jax.training.run` — :func:`train`, :func:`evaluate_run`, :func:`plot_run`,
  :func:`load_run`: what ``stso`` calls; :mod:`~stso_jax.training.preflight`, what can refuse
  a run before it compiles, and :mod:`~stso_jax.training.summary`, its ``summary.json``;
* :mod:`~stso_jax.training.compare` — :func:`compare_runs`, what ``stso compare`` prints;
* :mod:`~stso_jax.training.status` — :func:`run_status`, what ``stso status`` prints (no JAX);
* :mod:`~stso_jax.training.devices` — how many devices, decided before JAX starts.

Names load on first use (the run directory and config modules import no JAX).
"""

import importlib

_EXPORTS = {
    "TrainState": "core",
    "make_train": "core",
    "Trainer": "trainer",
    "TrainResult": "trainer",
    "RunConfig": "run_config",
    "configure_devices": "devices",
    "Run": "run",
    "evaluate_run": "run",
    "load_run": "run",
    "plot_run": "run",
    "train": "run",
    "compare_runs": "compare",
    "run_status": "status",
}

__all__ = list(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
