"""Where a run stands, read from its files without starting JAX: :func:`run_status`, what
``stso status`` prints (for a sweep's "which runs are done, which to resume?").
"""

from __future__ import annotations

import pathlib

from stso_jax.training.run_config import RunConfig
from stso_jax.training.run_dir import RunDirectory


def run_status(path) -> dict:
    """The state of the run in ``path``, from its ``config.json``, ``summary.json``, lock and
    checkpoint folders (nothing is written, no lock is taken).

    Returns:
        ``{"path", "problem", "status", "in_use_by", "iterations", "planned", "done",
        "state_cost_ratio", "message", "resume"}``: ``status`` is the summary's
        (``completed``, ``interrupted``, ``non_finite``) or None before the run wrote one;
        ``in_use_by`` the process that holds the run now (training, evaluating) or None;
        ``iterations`` the step of its newest checkpoint (0 without one: what a resume
        starts from, current while it trains); ``planned`` ``config.json``'s iterations;
        ``done`` whether the run was trained and evaluated to the end (status ``completed``
        at the planned iterations, not in use); ``state_cost_ratio`` the summary's held-out
        controlled over uncontrolled state cost (None before an evaluation of its latest
        design); ``message`` the summary's one line; ``resume`` the command that goes on
        (None for a done or used run, or one the guard stopped).
    Raises:
        ValueError: ``path`` is not a run directory, or its ``config.json`` or
            ``summary.json`` cannot be read.
    """
    run_dir = RunDirectory(path)
    if not run_dir.config.is_file():
        raise ValueError(run_dir.not_a_run())
    config = RunConfig.load(run_dir.config)
    summary = run_dir.read_summary()
    steps = run_dir.checkpoint_steps()
    holder = run_dir.in_use_by()
    planned = config.train.iterations
    status = summary.get("status")
    done = holder is None and status == "completed" and summary.get("iterations") == planned
    resume = None
    if holder is None and not done and status != "non_finite":
        resume = (
            f"stso train --resume {run_dir.path}"
            if config.problem is not None
            else f"stso_jax.train(problem, out={str(run_dir.path)!r}, resume=True)"
        )
    return {
        "path": str(run_dir.path),
        "problem": config.problem,
        "status": status,
        "in_use_by": holder,
        "iterations": steps[-1] if steps else 0,
        "planned": planned,
        "done": done,
        "state_cost_ratio": summary.get("state_cost_ratio"),
        "message": summary.get("message"),
        "resume": resume,
    }


def describe(status: dict) -> str:
    """One line of :func:`run_status`'s dict, as ``stso status`` prints it."""
    progress = f"checkpoint {status['iterations']} of {status['planned']} iterations"
    if status["in_use_by"] is not None:
        state = f"in use by {status['in_use_by']}: {progress}"
    elif status["done"]:
        ratio = status["state_cost_ratio"]
        held_out = (
            f"held-out state cost ratio {ratio:.4g}"
            if ratio is not None
            else f"held-out ratio not finite or not evaluated (stso plot {status['path']})"
        )
        state = f"done: {status['planned']} iterations, {held_out}"
    elif status["status"] is None:
        state = f"no summary yet (stopped before it wrote one): {progress}"
    else:
        state = f"{status['status']}: {progress}; {status['message']}"
    if status["resume"] is not None:
        state += f"; go on with: {status['resume']}"
    return f"{pathlib.Path(status['path'])}: {state}"
