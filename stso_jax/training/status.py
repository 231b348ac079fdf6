"""Where a run stands, read from its files without starting JAX: :func:`run_status`, what
``stso status`` prints (for a sweep's "which runs are done, which to resume?").
"""

from __future__ import annotations

import pathlib

from stso_jax.config import load_json_object
from stso_jax.training.run_dir import RunDirectory


def run_status(path) -> dict:
    """The state of the run in ``path``, from its ``config.json``, ``summary.json``, lock,
    checkpoint folders and ``figures/figures.json`` (nothing is written; the lock is only
    looked at, and its problem file is not imported).

    Returns:
        ``{"path", "problem", "status", "in_use_by", "iterations", "planned", "done",
        "state_cost_ratio", "message", "resume"}``: ``status`` is the summary's
        (``completed``, ``interrupted``, ``non_finite``) or None before the run wrote one;
        ``in_use_by`` the process that holds the run now (training, evaluating) or None;
        ``iterations`` the step of its newest checkpoint (0 without one: what a resume
        starts from, current while it trains); ``planned`` ``config.json``'s iterations;
        ``done`` whether the run was trained and evaluated to the end (status ``completed``
        at the planned iterations, not in use); ``figures`` whether a done run's figures are
        of its final design (False: not drawn, drawn of an earlier one, or one is missing;
        ``resume`` then draws them); ``state_cost_ratio`` the summary's held-out
        controlled over uncontrolled state cost (None before an evaluation of its latest
        design); ``message`` the summary's one line; ``resume`` the command that goes on
        (None for a run in use, one the guard stopped, or one done with its figures).
    Raises:
        ValueError: ``path`` is not a run directory, or its ``config.json`` or
            ``summary.json`` cannot be read.
    """
    run_dir = RunDirectory(path)
    if not run_dir.config.is_file():
        raise ValueError(run_dir.not_a_run())
    # config.json as it is: loading it as a RunConfig would import the run's problem file
    stored = load_json_object(run_dir.config, "config")
    problem = stored.get("problem")
    planned = (stored.get("train_config") or {}).get("iterations")
    if isinstance(planned, bool) or not isinstance(planned, int):
        raise ValueError(f"{run_dir.config} has no train_config.iterations (an integer)")
    summary = run_dir.read_summary()
    steps = run_dir.checkpoint_steps()
    holder = run_dir.in_use_by()
    status = summary.get("status")
    done = holder is None and status == "completed" and summary.get("iterations") == planned
    # figures of a version that did not record their design's iteration count as the run's
    drawn_of = run_dir.figures_iteration()
    drawn = done and run_dir.figures_whole() and drawn_of in (None, planned)
    resume = None
    quoted = repr(str(run_dir.path))
    if holder is None and not done and status != "non_finite":
        resume = (
            f"stso train --resume {run_dir.path}"
            if problem is not None
            else f"stso_jax.train(problem, out={quoted}, resume=True)"
        )
    elif done and not drawn:  # evaluated, but its figures are of an earlier design or none
        resume = (
            f"stso plot {run_dir.path}"
            if problem is not None
            else f"stso_jax.plot_run({quoted}, problem=problem)"
        )
    return {
        "path": str(run_dir.path),
        "problem": problem,
        "status": status,
        "in_use_by": holder,
        "iterations": steps[-1] if steps else 0,
        "planned": planned,
        "done": done,
        "figures": drawn,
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
        held_out = f"held-out state cost ratio {ratio:.4g}" if ratio is not None else "no ratio"
        drawn = "" if status["figures"] else ", figures not drawn of this design"
        state = f"done: {status['planned']} iterations, {held_out}{drawn}"
    elif status["status"] is None:
        state = f"no summary yet (stopped before it wrote one): {progress}"
    else:
        state = f"{status['status']}: {progress}; {status['message']}"
    if status["resume"] is not None:
        state += f"; go on with: {status['resume']}"
    return f"{pathlib.Path(status['path'])}: {state}"
