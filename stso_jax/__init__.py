"""stso_jax — stochastic spatio-temporal optimisation of policies and actuators for SPDEs.

The public API, in the order data flows (DESIGN.md §1): grid and operators, SPDE kernels,
noise, actuation, policies, costs, the problem, rollouts, the loss, the optimiser and the
jitted update, and training (Trainer, train, evaluation).
"""

from stso_jax.actuation import (
    AbstractActuation,
    FootprintActuation,
    GaussianActuation,
    IndicatorActuation,
    gram_matrix,
    project,
)
from stso_jax.config import RunConfig, TrainConfig
from stso_jax.cost import AbstractCost, TrackingCost, region_mask, region_tracking_cost
from stso_jax.evaluation import Evaluation, evaluate
from stso_jax.grid import Grid, Grid1D, Grid2D
from stso_jax.hydrostat import HydrostatActuation
from stso_jax.loss import ESTIMATORS, effective_sample_size, log_weights, objective
from stso_jax.noise import cylindrical_increment
from stso_jax.operators import (
    biharmonic_simply_supported,
    dense_matrix,
    derivative,
    laplacian,
    second_derivative,
)
from stso_jax.optim import (
    SNAP_MODES,
    GridSnapState,
    OptimizerConfig,
    grid_snap,
    keep_at_least,
    make_optimizer,
)
from stso_jax.policies import CNN, MLP
from stso_jax.problem import Design, Problem
from stso_jax.rollout import Trajectory, batch_rollout, integrate, rollout
from stso_jax.solvers import DenseImplicitSolver, SeparableImplicitSolver
from stso_jax.spde import (
    AbstractSPDE,
    BurgersEquation,
    EulerBernoulliBeam,
    HeatEquation,
    NagumoEquation,
    SemilinearSPDE,
    SoftLimb,
    limb_grid,
)
from stso_jax.training import (
    Trainer,
    TrainResult,
    TrainState,
    configure_devices,
    evaluate_run,
    make_train,
    train,
)
from stso_jax.update import make_loss, make_update

__version__ = "0.1.0"

__all__ = [
    "Evaluation",
    "RunConfig",
    "TrainConfig",
    "TrainResult",
    "TrainState",
    "Trainer",
    "configure_devices",
    "evaluate",
    "evaluate_run",
    "make_train",
    "train",
    "AbstractActuation",
    "AbstractCost",
    "AbstractSPDE",
    "BurgersEquation",
    "CNN",
    "DenseImplicitSolver",
    "Design",
    "ESTIMATORS",
    "EulerBernoulliBeam",
    "FootprintActuation",
    "GaussianActuation",
    "Grid",
    "Grid1D",
    "Grid2D",
    "GridSnapState",
    "HeatEquation",
    "HydrostatActuation",
    "IndicatorActuation",
    "MLP",
    "NagumoEquation",
    "OptimizerConfig",
    "Problem",
    "SNAP_MODES",
    "SemilinearSPDE",
    "SoftLimb",
    "SeparableImplicitSolver",
    "TrackingCost",
    "Trajectory",
    "batch_rollout",
    "biharmonic_simply_supported",
    "cylindrical_increment",
    "dense_matrix",
    "derivative",
    "effective_sample_size",
    "grid_snap",
    "gram_matrix",
    "integrate",
    "keep_at_least",
    "laplacian",
    "limb_grid",
    "log_weights",
    "make_loss",
    "make_optimizer",
    "make_update",
    "objective",
    "project",
    "region_mask",
    "region_tracking_cost",
    "rollout",
    "second_derivative",
]
