"""Shared pieces of the studies: a training loop over the Trainer's pure core, held-out
evaluation, and JSON results.

Keys (those of :mod:`stso_jax.keys`): the design is initialised from ``fold_in(key(seed), 0)``,
training iteration ``i`` uses ``fold_in(fold_in(key(seed), 1), i)``; the studies train on one
device, so a study's run is ``stso train NAME --seed S --devices 1 --set max_cost_jump=null``
update for update. Evaluations use ``key(EVAL_SEED)``, a stream no
training run touches, and the controlled and uncontrolled systems of an evaluation share their
noise (the same per-rollout keys), so their costs are compared on common random numbers.

Run the studies from the repository root, e.g. ``.venv/bin/python studies/estimators.py``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

import stso_jax as stso
from stso_jax import problems
from stso_jax.config import DEFAULT_ESTIMATOR
from stso_jax.training.core import make_train
from stso_jax.training.starts import screen, start_design

EVAL_SEED = 10_000
RESULTS = pathlib.Path(__file__).parent / "results"
FIGURES = pathlib.Path(__file__).parent.parent / "docs" / "figures"


@dataclasses.dataclass
class RunResult:
    """A finished training run: final design, per-iteration metrics, wall time."""

    design: dict
    history: dict
    seconds: float
    diverged_at: int | None = None
    first_seconds: float = 0.0


def build(name, **overrides):
    """Problem ``name`` at its default config with ``overrides`` applied."""
    entry = problems.get(name)
    return entry.build(entry.config_type(**overrides))


def default_rates(name) -> dict:
    """The learning rates a problem registers in its ``train_defaults``."""
    defaults = problems.get(name).train_defaults
    return {k: v for k, v in defaults.items() if k.endswith("_lr")}


def train(
    problem,
    *,
    iterations,
    rollouts,
    seed=0,
    estimator="pathwise",
    optimizer=None,
    design=None,
    phase_fn=None,
    starts=1,
    start_iterations=100,
):
    """``iterations`` STSO updates through the Trainer's pure core
    (:func:`stso_jax.training.core.make_train`) on one device with the guard off; stops at the
    first update whose loss, gradient or design is not finite, recording where (the design
    before that update is kept).

    ``design`` replaces the initial design drawn from the seed. ``phase_fn(i) ->
    OptimizerConfig`` switches optimiser configs during the run (each switch starts a fresh
    optimiser state), for alternating policy / position optimisation. ``starts`` > 1 first
    screens that many initial designs as ``stso train`` does
    (:mod:`stso_jax.training.starts`) and trains from the chosen one (unless ``design`` is
    given).
    """
    optimizer = optimizer or stso.OptimizerConfig()
    cache = {}

    def train_config(config):
        return stso.TrainConfig(
            iterations=iterations,
            rollouts=rollouts,
            seed=seed,
            estimator=estimator,
            optimizer=config,
            devices=1,
            max_cost_jump=None,
            starts=starts,
            start_iterations=start_iterations,
        )

    def core(config):
        if config not in cache:
            cache[config] = make_train(problem, train_config(config))
        return cache[config]

    if starts > 1 and design is None:
        first = phase_fn(0) if phase_fn else optimizer
        report = screen(problem, train_config(first), *core(first))
        design = start_design(problem, seed, report["chosen"])
    current, state, diverged_at, first_seconds = None, None, None, 0.0
    names = ("state_cost_mean", "control_effort", "ess", "loss", "grad_norm")
    history = {k: [] for k in names}
    start = time.perf_counter()
    for i in range(iterations):
        config = phase_fn(i) if phase_fn else optimizer
        init_fn, step_fn = core(config)
        if config != current:
            if state is not None:
                design = state.design
            state = init_fn(design)._replace(iteration=jnp.asarray(i, jnp.int32))
            current = config
        before = state.design
        state, metrics = step_fn(state)
        for k in names:
            history[k].append(float(metrics[k]))
        if bool(metrics["skipped"]):
            diverged_at = i
            state = state._replace(design=before)
            break
        if i == 0:
            first_seconds = time.perf_counter() - start
    history = {k: np.asarray(v) for k, v in history.items()}
    design = jax.tree.map(np.asarray, state.design)
    return RunResult(design, history, time.perf_counter() - start, diverged_at, first_seconds)


def evaluate(problem, design, n_rollouts=500, save_every=None, seed=EVAL_SEED):
    """Held-out controlled and uncontrolled :class:`~stso_jax.Trajectory` batches (NumPy)."""
    key = jax.random.key(seed)

    @jax.jit
    def run(design):
        c = stso.batch_rollout(
            problem, design, key, n_rollouts, options=stso.RolloutOptions(save_every=save_every)
        )
        free = stso.RolloutOptions(save_every=save_every, controlled=False)
        u = stso.batch_rollout(problem, design, key, n_rollouts, options=free)
        return c, u

    c, u = run(design)
    return jax.tree.map(np.asarray, c), jax.tree.map(np.asarray, u)


def summarise(problem, design, n_rollouts=500) -> dict:
    """Held-out state costs (controlled, uncontrolled, ratio), control effort and magnitudes."""
    c, u = evaluate(problem, design, n_rollouts)
    jc, ju = c.state_cost, u.state_cost
    return {
        "J_controlled": float(jc.mean()),
        "J_controlled_se": float(jc.std() / math.sqrt(jc.size)),
        "J_uncontrolled": float(ju.mean()),
        "J_uncontrolled_se": float(ju.std() / math.sqrt(ju.size)),
        "ratio": float(jc.mean() / ju.mean()),
        "control_effort": float(c.energy_term.mean()),
        "mean_abs_u": np.abs(c.controls).mean(axis=(0, 1)).tolist(),
        "positions": np.asarray(design["actuators"]["position"])[:, 0].tolist(),
        "eval_rollouts": n_rollouts,
    }


def save(name: str, data) -> pathlib.Path:
    """Write ``data`` to ``studies/results/<name>.json``."""
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(data, indent=1, default=_plain))
    return path


def load(name: str):
    return json.loads((RESULTS / f"{name}.json").read_text())


def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot serialise {type(value).__name__}")


def run_variant(
    folder: str,
    variant: str,
    seed: int,
    name: str,
    *,
    rates=None,
    design_fn=None,
    phase_fn=None,
    estimator=None,
    iterations=None,
    eval_rollouts=1000,
) -> dict:
    """Train one variant of problem ``name`` at its defaults (cached in
    ``studies/results/<folder>/<variant>-<seed>.json``) and evaluate it on held-out noise.

    Args:
        rates: learning-rate overrides on the problem's registered ones.
        design_fn: ``(problem, design) -> design`` applied to the initial design.
        phase_fn: ``(rates) -> (i -> OptimizerConfig)`` for phased optimisation.
        estimator: default: the problem's registered one, else ``pathwise``.
        iterations: default: the problem's registered ``iterations``.
    """
    path = RESULTS / folder / f"{variant}-{seed}.json"
    if path.exists():
        return json.loads(path.read_text())
    problem = build(name)
    defaults = problems.get(name).train_defaults
    config = stso.OptimizerConfig(**{**default_rates(name), **(rates or {})})
    design = problem.init_design(stso.init_key(seed))
    if design_fn is not None:
        design = design_fn(problem, design)
    result = train(
        problem,
        iterations=iterations or defaults["iterations"],
        rollouts=defaults["rollouts"],
        seed=seed,
        estimator=estimator or defaults.get("estimator", DEFAULT_ESTIMATOR),
        optimizer=config,
        design=design,
        phase_fn=phase_fn(config) if phase_fn else None,
    )
    record = {
        "problem": name,
        "variant": variant,
        "seed": seed,
        "seconds": result.seconds,
        "first_iteration_seconds": result.first_seconds,
        "diverged_at": result.diverged_at,
        "state_cost": result.history["state_cost_mean"].tolist(),
        "eval": None
        if result.diverged_at is not None
        else summarise(problem, result.design, eval_rollouts),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record))
    save_design(path.with_suffix(".npz"), result.design)
    return record


def save_design(path, design) -> None:
    """The design pytree as an ``.npz`` of its leaves (restored by :func:`load_design`)."""
    leaves = jax.tree.leaves(design)
    np.savez(path, *[np.asarray(leaf) for leaf in leaves])


def load_design(path, problem) -> dict:
    """A design saved by :func:`save_design`, on the tree structure of ``problem``'s designs."""
    template = problem.init_design(jax.random.key(0))
    with np.load(path) as data:
        leaves = [data[f"arr_{i}"] for i in range(len(data.files))]
    return jax.tree.unflatten(jax.tree.structure(template), leaves)


def load_variants(folder: str) -> dict:
    """``{variant: [record per seed, ...]}`` of the stored runs of a study."""
    out = {}
    for path in sorted((RESULTS / folder).glob("*-[0-9].json")):
        record = json.loads(path.read_text())
        out.setdefault(record["variant"], []).append(record)
    return out
