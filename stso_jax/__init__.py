"""stso_jax — stochastic spatio-temporal optimisation of policies and actuators for SPDEs.

The public API, in the order data flows: grid and operators, SPDE kernels, noise, actuation,
policies, costs, the problem, rollouts, the loss, the optimiser and the jitted update, and
training, evaluation and runs. Every name is loaded on first use, so that ``import stso_jax``
and the command line's ``--help``, ``stso list`` and ``stso show`` do not start JAX.
"""

from __future__ import annotations

import importlib
import pkgutil
import typing

__version__ = "0.2.0"

# public name -> the module that defines it
_EXPORTS = {
    # grids and finite differences
    "Grid": "stso_jax.grid",
    "Grid1D": "stso_jax.grid",
    "Grid2D": "stso_jax.grid",
    "Grid3D": "stso_jax.grid",
    "biharmonic": "stso_jax.operators",
    "biharmonic_simply_supported": "stso_jax.operators",
    "fourth_derivative": "stso_jax.operators",
    "dense_matrix": "stso_jax.operators",
    "derivative": "stso_jax.operators",
    "laplacian": "stso_jax.operators",
    "second_derivative": "stso_jax.operators",
    "DenseImplicitSolver": "stso_jax.solvers",
    "SeparableImplicitSolver": "stso_jax.solvers",
    "SpectralImplicitSolver": "stso_jax.solvers",
    "diagonal_symbol": "stso_jax.solvers",
    "SpectralBasis": "stso_jax.transforms",
    "DensePropagator": "stso_jax.exponential",
    "SpectralPropagator": "stso_jax.exponential",
    # SPDEs
    "AbstractSPDE": "stso_jax.spde",
    "BurgersEquation": "stso_jax.spde",
    "EulerBernoulliBeam": "stso_jax.spde",
    "HeatEquation": "stso_jax.spde",
    "NagumoEquation": "stso_jax.spde",
    "RandomSineField": "stso_jax.spde",
    "SemilinearSPDE": "stso_jax.spde",
    "SoftLimb": "stso_jax.spde",
    "limb_grid": "stso_jax.spde",
    "cylindrical_increment": "stso_jax.noise",
    "SpectralCovariance": "stso_jax.coloured_noise",
    "power_law_eigenvalues": "stso_jax.coloured_noise",
    "even_nodes": "stso_jax.placement",
    "even_positions": "stso_jax.placement",
    "AllenCahnEquation": "stso_jax.spde",
    "CahnHilliardEquation": "stso_jax.spde",
    "ConvectionDiffusionReaction": "stso_jax.spde",
    "FisherKPPEquation": "stso_jax.spde",
    "KuramotoSivashinsky": "stso_jax.spde",
    # actuation, policies, costs, the problem
    "AbstractActuation": "stso_jax.actuation",
    "ActuatorParameter": "stso_jax.actuation",
    "FootprintActuation": "stso_jax.actuation",
    "GaussianActuation": "stso_jax.actuation",
    "IndicatorActuation": "stso_jax.actuation",
    "footprint_offsets": "stso_jax.actuation",
    "gram_matrix": "stso_jax.actuation",
    "project": "stso_jax.actuation",
    "HydrostatActuation": "stso_jax.actuation",
    "CNN": "stso_jax.policies",
    "MLP": "stso_jax.policies",
    "ModalMLP": "stso_jax.policies",
    "TimeVaryingAffine": "stso_jax.policies",
    "AbstractCost": "stso_jax.cost",
    "TrackingCost": "stso_jax.cost",
    "region_mask": "stso_jax.cost",
    "region_tracking_cost": "stso_jax.cost",
    "Design": "stso_jax.problem",
    "Problem": "stso_jax.problem",
    # rollouts, loss, optimiser, update
    "RolloutOptions": "stso_jax.rollouts",
    "Trajectory": "stso_jax.rollouts",
    "batch_rollout": "stso_jax.rollouts",
    "integrate": "stso_jax.rollouts",
    "rollout": "stso_jax.rollouts",
    "AbstractEstimator": "stso_jax.loss",
    "Direct": "stso_jax.loss",
    "LikelihoodRatio": "stso_jax.loss",
    "Naive": "stso_jax.loss",
    "Pathwise": "stso_jax.loss",
    "effective_sample_size": "stso_jax.loss",
    "log_weights": "stso_jax.loss",
    "objective": "stso_jax.loss",
    "ESTIMATORS": "stso_jax.config",
    "SNAP_MODES": "stso_jax.config",
    "OptimizerConfig": "stso_jax.config",
    "TrainConfig": "stso_jax.config",
    "GridSnapState": "stso_jax.optim",
    "RunningNormState": "stso_jax.optim",
    "clip_to_running_norm": "stso_jax.optim",
    "grid_snap": "stso_jax.optim",
    "keep_at_least": "stso_jax.optim",
    "make_optimizer": "stso_jax.optim",
    "make_loss": "stso_jax.update",
    "make_update": "stso_jax.update",
    # problems, training, evaluation, runs
    "ProblemEntry": "stso_jax.problems.registry",
    "register_problem": "stso_jax.problems.registry",
    "Evaluation": "stso_jax.evaluation",
    "RolloutStatistics": "stso_jax.evaluation",
    "evaluate": "stso_jax.evaluation",
    "RunConfig": "stso_jax.training.run_config",
    "TrainState": "stso_jax.training.core",
    "make_train": "stso_jax.training.core",
    "Trainer": "stso_jax.training.trainer",
    "TrainResult": "stso_jax.training.trainer",
    "configure_devices": "stso_jax.training.devices",
    "init_key": "stso_jax.keys",
    "train_key": "stso_jax.keys",
    "evaluation_key": "stso_jax.keys",
    "Run": "stso_jax.training.run",
    "evaluate_run": "stso_jax.training.run",
    "load_run": "stso_jax.training.run",
    "plot_run": "stso_jax.training.run",
    "train": "stso_jax.training.run",
    "compare_runs": "stso_jax.training.compare",
    "run_status": "stso_jax.training.status",
    # exact baselines of linear-quadratic problems
    "CodesignResult": "stso_jax.baselines",
    "LQModel": "stso_jax.baselines",
    "LQRSolution": "stso_jax.baselines",
    "lq_codesign": "stso_jax.baselines",
    "lq_gaps": "stso_jax.baselines",
    "lq_model": "stso_jax.baselines",
    "lq_value": "stso_jax.baselines",
    "lqr": "stso_jax.baselines",
}
# the public modules, reached as attributes (``stso_jax.coloured_noise``) and loaded on use
_SUBMODULES = tuple(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module 'stso_jax' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__, *_SUBMODULES})


if typing.TYPE_CHECKING:  # for type checkers and editors; at run time names load on use
    from stso_jax.actuation import (  # noqa: F401
        AbstractActuation,
        ActuatorParameter,
        FootprintActuation,
        GaussianActuation,
        HydrostatActuation,
        IndicatorActuation,
        footprint_offsets,
        gram_matrix,
        project,
    )
    from stso_jax.baselines import (  # noqa: F401
        CodesignResult,
        LQModel,
        LQRSolution,
        lq_codesign,
        lq_gaps,
        lq_model,
        lq_value,
        lqr,
    )
    from stso_jax.coloured_noise import SpectralCovariance, power_law_eigenvalues  # noqa: F401
    from stso_jax.config import (  # noqa: F401
        ESTIMATORS,
        SNAP_MODES,
        OptimizerConfig,
        TrainConfig,
    )
    from stso_jax.cost import (  # noqa: F401
        AbstractCost,
        TrackingCost,
        region_mask,
        region_tracking_cost,
    )
    from stso_jax.evaluation import Evaluation, RolloutStatistics, evaluate  # noqa: F401
    from stso_jax.exponential import DensePropagator, SpectralPropagator  # noqa: F401
    from stso_jax.grid import Grid, Grid1D, Grid2D, Grid3D  # noqa: F401
    from stso_jax.keys import evaluation_key, init_key, train_key  # noqa: F401
    from stso_jax.loss import (  # noqa: F401
        AbstractEstimator,
        Direct,
        LikelihoodRatio,
        Naive,
        Pathwise,
        effective_sample_size,
        log_weights,
        objective,
    )
    from stso_jax.noise import cylindrical_increment  # noqa: F401
    from stso_jax.operators import (  # noqa: F401
        biharmonic,
        biharmonic_simply_supported,
        dense_matrix,
        derivative,
        fourth_derivative,
        laplacian,
        second_derivative,
    )
    from stso_jax.optim import (  # noqa: F401
        GridSnapState,
        RunningNormState,
        clip_to_running_norm,
        grid_snap,
        keep_at_least,
        make_optimizer,
    )
    from stso_jax.placement import even_nodes, even_positions  # noqa: F401
    from stso_jax.policies import CNN, MLP, ModalMLP, TimeVaryingAffine  # noqa: F401
    from stso_jax.problem import Design, Problem  # noqa: F401
    from stso_jax.problems.registry import ProblemEntry, register_problem  # noqa: F401
    from stso_jax.rollouts import (  # noqa: F401
        RolloutOptions,
        Trajectory,
        batch_rollout,
        integrate,
        rollout,
    )
    from stso_jax.solvers import (  # noqa: F401
        DenseImplicitSolver,
        SeparableImplicitSolver,
        SpectralImplicitSolver,
        diagonal_symbol,
    )
    from stso_jax.spde import (  # noqa: F401
        AbstractSPDE,
        AllenCahnEquation,
        BurgersEquation,
        CahnHilliardEquation,
        ConvectionDiffusionReaction,
        EulerBernoulliBeam,
        FisherKPPEquation,
        HeatEquation,
        KuramotoSivashinsky,
        NagumoEquation,
        RandomSineField,
        SemilinearSPDE,
        SoftLimb,
        limb_grid,
    )
    from stso_jax.training.compare import compare_runs  # noqa: F401
    from stso_jax.training.core import TrainState, make_train  # noqa: F401
    from stso_jax.training.devices import configure_devices  # noqa: F401
    from stso_jax.training.run import Run, evaluate_run, load_run, plot_run, train  # noqa: F401
    from stso_jax.training.run_config import RunConfig  # noqa: F401
    from stso_jax.training.status import run_status  # noqa: F401
    from stso_jax.training.trainer import Trainer, TrainResult  # noqa: F401
    from stso_jax.transforms import SpectralBasis  # noqa: F401
    from stso_jax.update import make_loss, make_update  # noqa: F401
