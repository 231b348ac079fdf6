"""The training configuration: how long, how many rollouts, which estimator, which rates.

A problem's physical and task parameters live in its own config dataclass
(:mod:`stso_jax.problems`); this one is shared by every problem, and each registered problem
overrides its defaults (``ProblemEntry.train_defaults``).
"""

from __future__ import annotations

import dataclasses

from stso_jax import _checks
from stso_jax.loss import ESTIMATORS
from stso_jax.optim import SNAP_MODES, OptimizerConfig


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Training hyper-parameters, validated at construction.

    Attributes:
        iterations: optimisation steps K (>= 1).
        rollouts: rollouts per step R (>= 1; a multiple of the device count).
        seed: integer seed of the run; training, evaluation and initialisation keys are
            disjoint streams derived from it.
        estimator: ``pathwise``, ``likelihood_ratio``, ``naive`` or ``direct``.
        snap: ``virtual``, ``round`` or ``none`` (grid snap of actuator positions).
        policy_lr, position_lr, width_lr: Adam learning rates (>= 0; 0 freezes the group).
        min_width: smallest actuator width (> 0), None for half the grid spacing.
        remat: rematerialise each time step in the backward pass.
        devices: devices to split the rollouts over, None for all.
        eval_every: iterations between evaluations on held-out noise (0: only at the end).
        eval_rollouts: rollouts of each evaluation (>= 1).
        checkpoint_every: iterations between checkpoints (>= 1).
        keep_checkpoints: how many recent checkpoints to keep besides the best (>= 1).
    """

    iterations: int = 400
    rollouts: int = 200
    seed: int = 0
    estimator: str = "pathwise"
    snap: str = "virtual"
    policy_lr: float = 1e-3
    position_lr: float = 1e-2
    width_lr: float = 0.0
    min_width: float | None = None
    remat: bool = True
    devices: int | None = None
    eval_every: int = 0
    eval_rollouts: int = 1000
    checkpoint_every: int = 50
    keep_checkpoints: int = 3

    def __post_init__(self):
        _checks.positive_int("iterations", self.iterations)
        _checks.positive_int("rollouts", self.rollouts)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        _checks.one_of("estimator", self.estimator, ESTIMATORS)
        _checks.one_of("snap", self.snap, SNAP_MODES)
        if self.devices is not None:
            _checks.positive_int("devices", self.devices)
        if isinstance(self.eval_every, bool) or not isinstance(self.eval_every, int) or (
            self.eval_every < 0
        ):
            raise ValueError(f"eval_every must be an integer >= 0, got {self.eval_every!r}")
        _checks.positive_int("eval_rollouts", self.eval_rollouts)
        _checks.positive_int("checkpoint_every", self.checkpoint_every)
        _checks.positive_int("keep_checkpoints", self.keep_checkpoints)
        _ = self.optimizer  # validates the learning rates and min_width

    @property
    def optimizer(self) -> OptimizerConfig:
        """The optimiser part of this config."""
        return OptimizerConfig(
            policy_lr=self.policy_lr,
            position_lr=self.position_lr,
            width_lr=self.width_lr,
            snap=self.snap,
            min_width=self.min_width,
        )
