"""Checkpoints of a run with orbax-checkpoint: the latest few and the best.

A checkpoint at step ``k`` (``k`` iterations done) holds two items:

* ``state`` — the :class:`~stso_jax.training.core.TrainState` (design, optimizer state,
  iteration), saved with ``StandardSave`` and restored into the structure of a fresh state;
* ``history`` — the metrics history (column name -> list of floats, one entry per iteration
  ``0..k-1``) as JSON, so a resumed run continues its ``metrics.csv`` exactly.

Retention: the ``keep`` most recent steps and the one with the lowest ``score`` (a float the
caller passes with each save; the Trainer uses the mean training state cost since the
previous checkpoint). Saves are synchronous, so a checkpoint is complete when ``save`` returns
(what Ctrl-C handling and the NaN guard rely on).
"""

from __future__ import annotations

import logging
import pathlib

import jax
import orbax.checkpoint as ocp

from stso_jax import _checks

_SCORE = "score"


class Checkpoints:
    """The checkpoints under ``directory`` (created on first save).

    Args:
        directory: e.g. ``DIR/checkpoints``.
        keep: how many of the most recent checkpoints to keep (>= 1), besides the best.
    """

    def __init__(self, directory, *, keep: int = 3):
        self.directory = pathlib.Path(directory).absolute()
        self.keep = _checks.positive_int("keep", keep)
        policies = ocp.checkpoint_managers
        options = ocp.CheckpointManagerOptions(
            best_fn=lambda metrics: metrics[_SCORE],
            best_mode="min",
            enable_async_checkpointing=False,
            preservation_policy=policies.AnyPreservationPolicy(
                [
                    policies.LatestN(n=keep),
                    policies.BestN(
                        get_metric_fn=lambda metrics: metrics[_SCORE], reverse=True, n=1
                    ),
                ]
            ),
        )
        # orbax logs every save and restore at INFO; a training loop needs none of that.
        logging.getLogger("absl").setLevel(logging.WARNING)
        self._manager = ocp.CheckpointManager(
            self.directory, options=options, item_names=("state", "history")
        )

    def save(self, step: int, state, history: dict, score: float) -> None:
        """Save ``state`` and ``history`` as step ``step`` with quality ``score`` (lower is
        better; a non-finite score is stored as +inf so it never counts as the best)."""
        score = float(score)
        if score != score or score in (float("inf"), float("-inf")):
            score = float("inf")
        self._manager.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(state), history=ocp.args.JsonSave(history)
            ),
            metrics={_SCORE: score},
            force=True,
        )

    def restore(self, target, step: int | None = None):
        """``(state, history)`` of ``step`` (default: the latest) into the structure, dtypes
        and shardings of ``target`` (a fresh state)."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise ValueError(f"no checkpoint found in {self.directory}")
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, target)
        restored = self._manager.restore(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardRestore(abstract), history=ocp.args.JsonRestore()
            ),
        )
        return restored["state"], restored["history"]

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def best_step(self) -> int | None:
        return self._manager.best_step()

    def all_steps(self) -> list[int]:
        return sorted(self._manager.all_steps())

    def close(self) -> None:
        self._manager.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
