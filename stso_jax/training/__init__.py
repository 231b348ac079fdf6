"""Training: a pure jitted core, an impure outer loop, and runs in directories.

* :mod:`~stso_jax.training.keys` — the disjoint key streams of a run;
* :mod:`~stso_jax.training.core` — ``make_train -> (init_fn, step_fn)``, the pure core;
* :mod:`~stso_jax.training.trainer` — :class:`Trainer`, the outer loop (progress, history,
  evaluation, checkpoints, NaN guard, Ctrl-C);
* :mod:`~stso_jax.training.run_dir` — the files of a run directory;
* :mod:`~stso_jax.training.run` — :func:`train` and :func:`evaluate_run`, what ``stso`` calls;
* :mod:`~stso_jax.training.devices` — CPU device count before JAX starts.
"""

from stso_jax.training.core import TrainState, make_train
from stso_jax.training.devices import configure_devices
from stso_jax.training.run import evaluate_run, train
from stso_jax.training.trainer import Trainer, TrainResult

__all__ = [
    "TrainResult",
    "TrainState",
    "Trainer",
    "configure_devices",
    "evaluate_run",
    "make_train",
    "train",
]
