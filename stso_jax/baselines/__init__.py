"""Baselines a co-design is measured against: exact LQ optima and RL on the same simulator.

* :mod:`~stso_jax.baselines.linear_model` — a linear-quadratic problem's chain as matrices;
* :mod:`~stso_jax.baselines.lqr` — the finite-horizon LQR at fixed actuators (exact optimum,
  time-varying affine gains as a library policy);
* :mod:`~stso_jax.baselines.codesign` — the LQ-optimal actuator placement;
* :mod:`~stso_jax.baselines.gaps` — a trained design's policy and design gaps;
* :mod:`~stso_jax.baselines.env` and :mod:`~stso_jax.baselines.ppo` — a gymnax environment
  view of any problem and PPO from rejax (optional: ``pip install 'stso_jax[rl]'``; not
  imported here).
"""

from stso_jax.baselines.codesign import CodesignResult, lq_codesign, node_search
from stso_jax.baselines.gaps import lq_gaps, objective_samples
from stso_jax.baselines.linear_model import LQModel, initial_moments, lq_model
from stso_jax.baselines.lqr import (
    LQRSolution,
    RiccatiSolution,
    lq_value,
    lqr,
    lqr_problem,
    optimal_value,
    riccati,
)

__all__ = [
    "CodesignResult",
    "LQModel",
    "LQRSolution",
    "RiccatiSolution",
    "initial_moments",
    "lq_codesign",
    "lq_gaps",
    "lq_model",
    "lq_value",
    "lqr",
    "lqr_problem",
    "node_search",
    "objective_samples",
    "optimal_value",
    "riccati",
]
