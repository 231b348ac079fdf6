"""Where a run stands, read from its files without starting JAX: :func:`run_status`, what
``stso status`` prints (for a sweep's "which runs are done, which to resume?").
"""

from __future__ import annotations

import pathlib
import shlex

from stso_jax.config import load_json_object
from stso_jax.training.run_dir import RunDirectory

STATUSES = ("completed", "interrupted", "non_finite")  # what summary.json's status may be


def run_status(path) -> dict:
    """The state of the run in ``path``, from its ``config.json``, ``summary.json``, lock,
    checkpoint folders and ``figures/figures.json`` (nothing is written; the lock is only
    looked at, and its problem file is not imported).

    Returns:
        ``{"path", "problem", "status", "in_use_by", "iterations", "planned", "done",
        "figures", "state_cost_ratio", "message", "resume", "missing_problem_file"}``:
        ``problem`` is ``config.json``'s (a registered name, or the problem file the run was
        trained from, ``lab.py:build``; ``summary.json`` holds the problem's own name), None
        for a run of a Problem object; ``status`` is the summary's (``completed``,
        ``interrupted``, ``non_finite``) or None before the run wrote one (or where it
        cannot be read: ``message`` says so);
        ``in_use_by`` the process that holds the run now (training, evaluating) or None;
        ``iterations`` the step of its newest checkpoint (0 without one: what a resume
        starts from, current while it trains); ``planned`` ``config.json``'s iterations;
        ``done`` whether the run was trained to the end and its summary says ``completed``
        at the planned iterations (evaluated, unless it was trained with ``--no-eval``), the
        checkpoint it describes is still there (not set aside as damaged), and it is not in
        use; ``figures`` whether a done run's figures are
        of its final design (False: not drawn, drawn of an earlier one, or one is missing;
        ``resume`` then draws them); ``state_cost_ratio`` the summary's held-out
        controlled over uncontrolled state cost (None before an evaluation of its latest
        design); ``message`` the summary's one line; ``resume`` the command that goes on,
        quoted for a shell (None for a run in use, one the guard stopped, one whose problem
        file is missing, or one done with its figures: a wrapper is finished with a run when
        ``done`` and ``resume`` is None); ``missing_problem_file`` the file of its
        ``problem_source`` if that does not exist (no command can go on until it is back).
    Raises:
        ValueError: ``path`` is not a run directory, or its ``config.json`` cannot be read.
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
    try:
        summary, unreadable = run_dir.read_summary(), None
    except ValueError as error:  # a resume or stso plot writes it again
        summary, unreadable = {}, str(error)
    status = summary.get("status")
    if status not in STATUSES:  # a hand-edited value: as if there were no summary
        status = None
    ratio = summary.get("state_cost_ratio")
    if isinstance(ratio, bool) or not isinstance(ratio, (int, float)):
        ratio = None
    steps = run_dir.checkpoint_steps()
    iterations = steps[-1] if steps else 0
    holder = run_dir.in_use_by()
    summarised = summary.get("iterations")
    # the checkpoint the summary describes is gone (set aside as damaged, or removed): what
    # is left is the newest one, which a resume trains on from
    lost = (
        isinstance(summarised, int) and not isinstance(summarised, bool) and summarised > iterations
    )
    done = holder is None and status == "completed" and summarised == planned and not lost
    # figures of a version that did not record their design's iteration count as the run's
    drawn = done and run_dir.figures_of(planned, or_unrecorded=True)
    missing = _missing_problem_file(stored.get("problem_source"))
    where = shlex.quote(str(run_dir.path))
    quoted = repr(str(run_dir.path))
    trained = status == "interrupted" and iterations >= planned  # stopped after training
    resume = None
    if holder is not None or missing or status == "non_finite" or (done and drawn):
        pass  # nothing to run: in use, its problem file is gone, stopped by the guard, done
    elif (done or trained) and not lost:  # evaluate and draw what is not yet
        resume = (
            f"stso plot {where}"
            if problem is not None
            else f"stso_jax.plot_run({quoted}, problem=problem)"
        )
    else:
        resume = (
            f"stso train --resume {where}"
            if problem is not None
            else f"stso_jax.train(problem, out={quoted}, resume=True)"
        )
    message = summary.get("message") if isinstance(summary.get("message"), str) else None
    if unreadable is not None:
        message = f"{unreadable} (stso train --resume or stso plot writes it again)"
    elif lost:
        ratio = None  # of a design that is gone
        left = (
            f"the newest intact one is {iterations}, and a resume trains on from it"
            if iterations
            else "no checkpoint is left, and a resume trains the run again from the start"
        )
        message = (
            f"its summary is of checkpoint {summarised}, which is gone (set aside as damaged, "
            f"or removed); {left} to the same result"
        )
    return {
        "path": str(run_dir.path),
        "problem": problem,
        "status": status,
        "in_use_by": holder,
        "iterations": iterations,
        "planned": planned,
        "done": done,
        "figures": drawn,
        "state_cost_ratio": ratio,
        "message": message,
        "resume": resume,
        "missing_problem_file": missing,
    }


def describe(status: dict) -> str:
    """One line of :func:`run_status`'s dict, as ``stso status`` prints it."""
    progress = f"checkpoint {status['iterations']} of {status['planned']} iterations"
    if status["in_use_by"] is not None:
        state = f"in use by {status['in_use_by']}: {progress}"
    elif status["done"]:
        ratio = status["state_cost_ratio"]
        held_out = f"held-out state cost ratio {ratio:.4g}" if ratio is not None else "no ratio"
        if ratio is not None and ratio >= 1.0:
            held_out += " (no better than no control)"
        drawn = "" if status["figures"] else ", figures not drawn of this design"
        state = f"done: {status['planned']} iterations, {held_out}{drawn}"
    elif status["status"] is None and status["message"] is None:
        state = f"no summary yet (stopped before it wrote one): {progress}"
    elif status["status"] is None:
        state = f"no readable summary: {progress}; {status['message']}"
    else:
        state = f"{status['status']}: {progress}; {status['message']}"
    if status["missing_problem_file"] is not None:
        state += (
            f"; its problem file {status['missing_problem_file']} is missing: put it back, or "
            "set problem_source in config.json to its new place"
        )
    if status["resume"] is not None and status["resume"] not in state:
        state += f"; go on with: {status['resume']}"
    return f"{pathlib.Path(status['path'])}: {state}"


def _missing_problem_file(source) -> str | None:
    """The file of a run's ``problem_source`` (``/abs/file.py:build``) if it does not exist,
    else None (a module reference, a registered problem or a Problem object's run)."""
    if not isinstance(source, str):
        return None
    file = source.rpartition(":")[0]
    return file if file.endswith(".py") and not pathlib.Path(file).is_file() else None
