"""The ``stso`` command: list and show problems, train, evaluate and plot runs.

    stso list
    stso show PROBLEM
    stso train PROBLEM [--out DIR] [--iterations N] [--rollouts R] [--seed S]
                       [--estimator direct|pathwise|likelihood_ratio|naive]
                       [--snap virtual|round|none] [--devices N] [--set FIELD=VALUE ...]
                       [--force] [--no-eval] [--no-plot] [--quiet]
    stso train --config FILE [--out DIR] [...]
    stso train --resume DIR [--iterations N] [--devices N]
    stso eval DIR [--rollouts R] [--seed S] [--checkpoint latest|best|STEP] [--overwrite]
                  [--baseline lqr] [--quiet]
    stso plot DIR
    stso compare DIR DIR [...] [--rollouts R] [--seed S] [--json FILE] [--plot FILE.png]
                 [--overwrite] [--quiet]

PROBLEM is a registered name (``stso list``) or a reference to a factory of one's own,
``module:attr`` or ``path/to/file.py:attr``. ``--set FIELD=VALUE`` reaches every field of the
problem's config and of the training config (``stso show PROBLEM`` lists them; VALUE is read
as JSON, else taken as a string).

Exit status: 0 done; 1 a numerical failure (training stopped on non-finite updates, or a
non-finite evaluation); 2 bad input (one line names the field or file and what is allowed);
70 an unexpected error (its traceback follows: a bug, or a failure no other status names);
74 an I/O failure (disk full, permission denied); 130 interrupted by SIGINT, SIGTERM or SIGHUP
(a checkpoint is saved; continue with ``stso train --resume DIR``, which runs a run stopped
before its first checkpoint from the start; a command stopped before it wrote its run
directory says "nothing was written": run it again as it was).

``--help``, ``list`` and ``show`` do not start JAX.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import json
import math
import os
import pathlib
import sys
import traceback
import warnings

from stso_jax import _checks
from stso_jax._files import finite_json, write_json
from stso_jax.config import (
    BASELINES,
    ESTIMATORS,
    LQ_PROBLEMS,
    SNAP_MODES,
    TrainConfig,
    describe_fields,
    parse_assignment,
    resolve_path,
)
from stso_jax.training import signals

EXIT_OK, EXIT_NUMERICAL, EXIT_USAGE, EXIT_IO, EXIT_INTERRUPTED = 0, 1, 2, 74, 130
EXIT_INTERNAL = 70  # sysexits' EX_SOFTWARE: an error none of the others describes (a bug)
FLAGS = ("iterations", "rollouts", "seed", "estimator", "snap", "devices")


class UsageError(Exception):
    """Bad input found by the command line itself: one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors as one line (``stso train: error: ...``), exit status 2, and
    no abbreviated flags (``--iteration`` is refused, not read as ``--iterations``: a prefix
    would change meaning the day another flag starts with it)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message):
        text = " ".join(message.split())
        self.exit(EXIT_USAGE, f"{self.prog}: error: {text} (see {self.prog} --help)\n")

    def parse_args(self, args=None, namespace=None):
        args, extra = self.parse_known_args(args, namespace)
        if extra:
            text = f"unrecognized arguments: {' '.join(extra)}"
            if getattr(args, "command", None) == "train" and any(
                "=" in w and not w.startswith("-") for w in extra
            ):
                # FIELD=VALUE after another flag: --set takes the words up to the next flag
                text += " (--set FIELD=VALUE ... ends at the next flag: write --set again after it)"
            if getattr(args, "command", None) == "train" and "--overwrite" in extra:
                text += " (stso train replaces a run's directory with --force)"
            self.error(text)
        return args


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="stso",
        description="Stochastic spatio-temporal optimisation: co-design a feedback policy and "
        "its actuators for a stochastic PDE.",
        epilog="Exit status: 0 done, 1 numerical failure, 2 bad input, 70 unexpected error "
        "(with its traceback), 74 I/O failure, 130 interrupted (continue with: stso train "
        "--resume DIR; or, where it says nothing was written, run the command again).",
    )
    commands = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=_Parser
    )
    commands.add_parser("list", help="the registered problems, with their descriptions")
    show = commands.add_parser(
        "show", help="a problem's config and training fields: type, default, meaning"
    )
    show.add_argument(
        "problem", metavar="PROBLEM", help="a name (stso list), module:attr or path/to/file.py:attr"
    )

    train = commands.add_parser(
        "train",
        help="train a problem into a run directory",
        description="Train a problem into a run directory, evaluate the final design on "
        "held-out noise and draw the figures. Defaults are the problem's (stso show PROBLEM).",
    )
    train.add_argument(
        "problem",
        nargs="?",
        metavar="PROBLEM",
        help="a registered name (stso list), module:attr or path/to/file.py:attr",
    )
    train.add_argument("--out", metavar="DIR", help="run directory (default: runs/PROBLEM)")
    train.add_argument(
        "--iterations", metavar="N", help="optimisation steps (default: the problem's)"
    )
    train.add_argument("--rollouts", metavar="R", help="rollouts per step (default: the problem's)")
    train.add_argument("--seed", metavar="S", help="seed of the run (default: 0)")
    train.add_argument(
        "--estimator",
        choices=ESTIMATORS,
        help="gradient estimator (default: the problem's, usually direct)",
    )
    train.add_argument(
        "--snap", choices=SNAP_MODES, help="grid snap of actuator positions (default: virtual)"
    )
    train.add_argument(
        "--devices",
        metavar="N",
        help="devices to split the rollouts over (default: as many cores as divide ROLLOUTS)",
    )
    train.add_argument(
        "--set",
        dest="assignments",
        action="append",
        nargs="+",
        default=[],
        metavar="FIELD=VALUE",
        help="set any problem or training field (VALUE as JSON); stso show PROBLEM lists them",
    )
    train.add_argument("--config", metavar="FILE", help="start from a run's config.json")
    train.add_argument("--resume", metavar="DIR", help="continue the run in DIR")
    train.add_argument("--force", action="store_true", help="overwrite the run in DIR")
    train.add_argument(
        "--no-eval",
        action="store_true",
        help="skip evaluation and figures (this command only: a later --resume or stso plot "
        "evaluates and draws)",
    )
    train.add_argument(
        "--no-plot",
        action="store_true",
        help="skip the figures (this command only: a later --resume or stso plot draws them)",
    )
    train.add_argument("--quiet", action="store_true", help="no progress output")

    evaluate = commands.add_parser(
        "eval",
        help="evaluate a run on fresh noise",
        description="Evaluate a run's design on an evaluation noise stream of its seed and "
        "write DIR/eval-seedS[-best|-stepN][-rR].json and .npz beside the training's results "
        "(-best or -stepN with --checkpoint, -rR with --rollouts).",
    )
    evaluate.add_argument("dir", metavar="DIR")
    evaluate.add_argument("--rollouts", metavar="R", help="default: the run's eval_rollouts")
    evaluate.add_argument(
        "--seed",
        metavar="S",
        default="0",
        help="evaluation stream, not the run's seed (read from DIR); 0, the default, is the "
        "one stso train reports, any other is fresh noise",
    )
    evaluate.add_argument(
        "--checkpoint", default="latest", help="latest, best or a step (default: latest)"
    )
    evaluate.add_argument("--overwrite", action="store_true", help="replace an earlier result")
    evaluate.add_argument(
        "--baseline",
        choices=BASELINES,
        help=f"also the gaps to the exact LQ optima (a linear-quadratic problem: {LQ_PROBLEMS}, "
        "or one of your own, docs/baselines.md)",
    )
    evaluate.add_argument("--quiet", action="store_true", help="no progress output")

    plot = commands.add_parser(
        "plot",
        help="draw a run's figures into DIR/figures",
        description="Draw a run's figures into DIR/figures. A run whose latest design has no "
        "held-out evaluation yet (trained with --no-eval, or stopped) is evaluated first, "
        "and the evaluation is added to its summary.json.",
    )
    plot.add_argument("dir", metavar="DIR")

    compare = commands.add_parser(
        "compare",
        help="put runs side by side (the first is the reference)",
        description="Put runs side by side: their held-out results from their summaries, or "
        "with --rollouts every run's latest design evaluated on one common noise, with each "
        "run's state cost relative to the first run's and its paired standard error.",
    )
    compare.add_argument("dirs", nargs="+", metavar="DIR")
    compare.add_argument(
        "--rollouts", metavar="R", help="evaluate every run on R rollouts of common noise"
    )
    compare.add_argument(
        "--seed", metavar="S", default="0", help="the common noise's evaluation stream (default: 0)"
    )
    compare.add_argument(
        "--json", metavar="FILE", help="also write the comparison as JSON (-: only it, to stdout)"
    )
    compare.add_argument(
        "--plot", metavar="FILE", help="draw the runs' training curves into FILE (.png)"
    )
    compare.add_argument("--overwrite", action="store_true", help="replace FILE if it exists")
    compare.add_argument("--quiet", action="store_true", help="no progress output")

    status = commands.add_parser(
        "status",
        help="where runs stand: done, in use, interrupted (and how to go on)",
        description="One line per run: done (with its held-out ratio), in use by a process, "
        "interrupted or stopped by the guard, its newest checkpoint of the planned iterations "
        "and the command that goes on. Reads the runs' files only: no JAX, no problem file "
        "imported, nothing written.",
    )
    status.add_argument("dirs", nargs="+", metavar="DIR")
    status.add_argument(
        "--json", action="store_true", help="a JSON list, one object per run, on stdout"
    )
    return parser


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as done:  # --help (0) or a usage error (2), already printed
        return done.code if isinstance(done.code, int) else EXIT_USAGE
    command = {
        "list": cmd_list,
        "show": cmd_show,
        "train": cmd_train,
        "eval": cmd_eval,
        "plot": cmd_plot,
        "compare": cmd_compare,
        "status": cmd_status,
    }[args.command]
    default_hook = sys.unraisablehook
    sys.unraisablehook = _quiet_unraisable
    with warnings.catch_warnings():
        warnings.showwarning = _warning_line
        _WARNED.clear()
        try:
            with signals.handled():  # from the start, so that every signal exits 130
                return command(args)
        except BrokenPipeError:  # stdout closed early (``stso show x | head``): not an error
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115
            return EXIT_OK
        except (UsageError, _checks.InputError) as error:
            return _fail(args, error, EXIT_USAGE)
        except OSError as error:
            return _fail(args, error, EXIT_IO, "I/O error: ")
        except KeyboardInterrupt as error:  # a second signal, or one while starting
            return _fail(args, _stopped_at_once(args, error), EXIT_INTERRUPTED)
        except _checks.NumericalError as error:
            return _fail(args, error, EXIT_NUMERICAL)
        except Exception as error:  # not bad input, I/O or numbers: with its traceback
            if _out_of_memory(error):  # the sizes asked for, not a bug: one line
                return _fail(
                    args,
                    f"out of memory ({type(error).__name__}): lower the sizes (grid, "
                    "rollouts, eval_rollouts, policy) or free memory",
                    EXIT_INTERNAL,
                )
            traceback.print_exc()
            notes = "".join(f"; {note}" for note in getattr(error, "__notes__", ()))
            return _fail(
                args,
                f"unexpected error ({type(error).__name__}: {error}){notes}; the traceback "
                "above says where it came from (your problem's code, memory, or a bug of "
                "stso_jax worth reporting)",
                EXIT_INTERNAL,
            )
        finally:
            # a damaged checkpoint's abandoned reads are collected now, under the quiet hook,
            # not at exit under the default one (a traceback each, 100 KB and more)
            checkpoints = sys.modules.get("stso_jax.training.checkpoints")
            if getattr(checkpoints, "abandoned_reads", False):
                gc.collect()
                checkpoints.abandoned_reads = False
            sys.unraisablehook = default_hook


def _out_of_memory(error: BaseException) -> bool:
    """Whether ``error`` says memory ran out: NumPy's ``MemoryError`` or XLA's
    ``RESOURCE_EXHAUSTED``."""
    return isinstance(error, MemoryError) or "RESOURCE_EXHAUSTED" in str(error)[:200]


def _held_back(thunk):
    """``thunk()`` with signals held back until it returns, for the imports that load JAX (the
    engine, the library's problems, a problem file of one's own): a signal raised inside an
    import would land in one of JAX's garbage-collection callbacks, which swallow it (the
    command then ran as if none had come); held back, it stops the command once the import is
    done, with nothing written."""
    try:
        with signals.critical():
            return thunk()
    except KeyboardInterrupt:
        raise _StoppedStarting from None


def _engine(module: str):
    """The engine module ``module``, imported (:func:`_held_back`) only after the command's own
    checks of the input, so that --help, list, show and bad input never start JAX."""
    return _held_back(lambda: importlib.import_module(module))


def _problem_inputs(thunk):
    """:func:`_inputs` of a ``thunk`` that imports the run's problem, held back."""
    return _held_back(lambda: _inputs(thunk))


class _StoppedStarting(KeyboardInterrupt):
    """A signal while the command loaded the engine: nothing was written."""


def cmd_list(args) -> int:
    from stso_jax.problems import registry  # on use: --help imports no problem module

    names = registry.names()
    width = max((len(n) for n in names), default=0)
    for name in names:
        print(f"{name:<{width}}  {registry.get(name).description}")
    return EXIT_OK


def cmd_show(args) -> int:
    from stso_jax.training.run_config import RunConfig  # on use: --help imports none

    run_config = _problem_inputs(lambda: RunConfig.default(args.problem))
    entry = run_config.entry
    print(f"{entry.name}: {entry.description}" if entry.description else entry.name)
    for title, config in (
        (f"problem fields ({entry.config_type.__name__})", run_config.problem_config),
        ("training fields", run_config.train),
    ):
        fields = describe_fields(config)
        print(f"\n{title}:")
        if not fields:
            print("  (none)")
        width = max((len(f.name) for f in fields), default=0)
        for f in fields:
            default = _show_value(f.default)
            print(f"  {f.name:<{width}}  {f.type} = {default}")
            if f.doc:
                print(f"  {'':<{width}}    {f.doc}")
    return EXIT_OK


def cmd_train(args) -> int:
    overrides = _overrides(args)
    if args.resume is not None:
        out, options = _resume_options(args, overrides)
    else:
        out, options = _new_options(args, overrides)
    train = _engine("stso_jax.training.run").train

    args.run_directory = out  # what a second signal's message names (main)
    result = train(
        out=out,
        progress=not args.quiet,
        evaluate_after=not args.no_eval,
        plot=not (args.no_plot or args.no_eval),
        **options,
    )
    if result.status == "interrupted":
        # a run trained to the end, stopped during its evaluation: the message names stso plot
        more = (
            ""
            if _trained(out, result.iterations)
            else f"; continue with: stso train --resume {out}"
        )
        print(f"stso train: {result.message}{more}")
        return EXIT_INTERRUPTED
    if result.status == "non_finite":
        print(f"stso train: error: {result.message}", file=sys.stderr)
        return EXIT_NUMERICAL
    print(f"stso train: {result.message}; run directory {out}")
    if result.summary is not None and "state_cost_controlled_mean" in result.summary:
        _print_summary(result.summary)
    return EXIT_OK


def _overrides(args) -> dict:
    """The fields ``stso train``'s flags and ``--set`` give, by name."""
    # given: each field set, as "train.PATH" or "problem.NAME", and how it was typed. A flag
    # names the training field, also where the problem's config has a field of that name
    # (a problem's own seed or iterations).
    overrides, given = {}, {}
    for flag in FLAGS:
        value = getattr(args, flag)
        if value is not None:
            key = f"train.{resolve_path(TrainConfig, flag)}"
            overrides[key] = parse_assignment(f"{flag}={value}")[1]
            given[key] = f"--{flag} {value}"
    for group in args.assignments:
        for item in group:
            field, value = _inputs(lambda item=item: parse_assignment(item))
            key = _field_key(field)
            if key in given:  # either would win over the other, silently
                shown = key.split(".", 1)[1]
                raise UsageError(f"{shown} is given twice ({given[key]} and --set {item})")
            given[key] = f"--set {item}"
            overrides[field] = value
    return overrides


def _field_key(field: str) -> str:
    """``train.PATH`` or ``problem.NAME`` for a ``--set`` field as typed: ``problem.`` and
    ``train.`` say which config; a bare name is the training field it resolves to, if any
    (RunConfig.with_overrides refuses a bare name that both configs have)."""
    if field.startswith("problem."):
        return field
    train_path = resolve_path(TrainConfig, field.removeprefix("train."))
    if train_path is not None:
        return f"train.{train_path}"
    return field if field.startswith("train.") else f"problem.{field}"


def _resume_options(args, overrides: dict) -> tuple[pathlib.Path, dict]:
    """``(run directory, train()'s options)`` of ``stso train --resume DIR``."""
    from stso_jax.training.run_config import RunConfig  # on use: --help imports none

    if args.force:
        raise UsageError("--resume and --force exclude each other")
    if args.out is not None and pathlib.Path(args.out) != pathlib.Path(args.resume):
        raise UsageError("--out must be the --resume directory (or left out)")
    if args.config is not None:
        raise UsageError("--config cannot be combined with --resume (the run has its own)")
    out = pathlib.Path(args.resume)
    stored = out / "config.json"
    if not stored.is_file():
        raise UsageError(f"cannot resume: {stored} does not exist")
    run_config = _problem_inputs(lambda: RunConfig.load(stored))
    if run_config.problem is None:
        raise UsageError(_object_run(out))
    # the run's own problem, imported from its config.json's source wherever this runs
    return out, dict(problem=args.problem, resume=True, **overrides)


def _new_options(args, overrides: dict) -> tuple[pathlib.Path, dict]:
    """``(run directory, train()'s options)`` of a new run: ``stso train PROBLEM`` or
    ``--config FILE``."""
    from stso_jax.training.run_config import RunConfig  # on use: --help imports none
    from stso_jax.training.run_dir import RunDirectory

    if args.config is not None:
        run_config = _problem_inputs(lambda: RunConfig.load(args.config))
        if run_config.problem is None:
            raise UsageError(_object_run(args.config))
        if args.problem is not None and args.problem != run_config.problem:
            raise UsageError(
                f"problem {args.problem!r} differs from {run_config.problem!r} in {args.config}"
            )
    elif args.problem is None:
        raise UsageError("train needs a PROBLEM (see stso list) or --config FILE")
    else:
        run_config = _problem_inputs(lambda: RunConfig.default(args.problem))
    run_config = _inputs(lambda: run_config.with_overrides(overrides))
    if args.out == "":
        raise UsageError("--out must name a directory, got ''")
    out = pathlib.Path(args.out or f"runs/{_default_dir(run_config.problem)}")
    _inputs(RunDirectory(out).check_path)  # a file there: said before the engine starts
    options = dict(
        # a --config file's problem from where that run found it, not from here
        problem=run_config.entry if args.config is not None else run_config.problem,
        config=run_config.train,
        problem_config=run_config.problem_config,
        force=args.force,
    )
    return out, options


def cmd_eval(args) -> int:
    rollouts = None
    if args.rollouts is not None:
        rollouts = _inputs(
            lambda: _checks.positive_int("rollouts", parse_assignment(f"r={args.rollouts}")[1])
        )
    seed = _inputs(lambda: _checks.eval_seed("seed", parse_assignment(f"s={args.seed}")[1]))
    checkpoint = args.checkpoint
    if checkpoint not in ("latest", "best"):
        if not (checkpoint.isascii() and checkpoint.isdigit()):
            raise UsageError(
                f"--checkpoint must be latest, best or a step (an integer >= 0), got {checkpoint!r}"
            )
        checkpoint = int(checkpoint)
    _check_run_dir(args.dir)
    _devices_as_trained(args.dir)
    evaluate_run = _engine("stso_jax.training.run").evaluate_run

    summary = evaluate_run(
        args.dir,
        rollouts=rollouts,
        eval_seed=seed,
        checkpoint=checkpoint,
        overwrite=args.overwrite,
        progress=not args.quiet,
        baseline=args.baseline,
    )
    _print_summary(summary)
    if "lqr" in summary:
        _print_gaps(summary["lqr"])
    print(f"written to {summary['path']} (training results unchanged)")
    return EXIT_OK


def cmd_plot(args) -> int:
    _check_run_dir(args.dir)
    _devices_as_trained(args.dir)
    plot_run = _engine("stso_jax.training.run").plot_run

    for path in plot_run(args.dir):
        print(path)
    return EXIT_OK


def cmd_compare(args) -> int:
    from stso_jax.training.run_dir import RunDirectory  # on use: it imports no JAX

    rollouts = None if args.rollouts is None else parse_assignment(f"r={args.rollouts}")[1]
    seed = _inputs(lambda: _checks.eval_seed("seed", parse_assignment(f"s={args.seed}")[1]))
    for option, path in (("--json", args.json), ("--plot", args.plot)):
        if path is None or (option == "--json" and path == "-"):
            continue
        target = pathlib.Path(path)
        if target.is_symlink() or (target.exists() and not target.is_file()):
            # the file is written beside and renamed over: a device or a link would be replaced
            raise UsageError(
                f"{option} must name a regular file, got {path}"
                + (" (--json - writes to stdout)" if option == "--json" else "")
            )
        if target.exists() and not args.overwrite:
            raise UsageError(f"{path} exists; pass --overwrite to replace it ({option})")
        if not pathlib.Path(path).absolute().parent.is_dir():  # before any evaluation
            raise UsageError(f"{option}: the directory of {path} does not exist")
        owners = [d for d in args.dirs if RunDirectory(d).owns(target)]
        if owners:  # compare writes nothing of a run's: not even by its own --json
            raise UsageError(
                f"{option} {path} is a file of the compared run {owners[0]}; write it elsewhere"
            )
    if args.plot is not None and not args.plot.endswith(".png"):
        raise UsageError(f"--plot must name a .png file, got {args.plot!r}")
    engine = _engine("stso_jax.training.compare")
    compare_runs, plot_comparison = engine.compare_runs, engine.plot_comparison

    comparison = _inputs(
        lambda: compare_runs(args.dirs, rollouts=rollouts, eval_seed=seed, progress=not args.quiet)
    )
    if args.json == "-":  # the JSON alone on stdout, for a script to read
        json.dump(finite_json(comparison), sys.stdout, indent=1)
        print()
    else:
        _print_comparison(comparison)
    if args.json not in (None, "-"):
        write_json(args.json, comparison)
        print(f"written to {args.json}")
    if args.plot is not None:
        print(f"written to {plot_comparison(comparison, args.plot)}")
    return EXIT_OK


def cmd_status(args) -> int:
    from stso_jax.training.status import describe, run_status  # on use; it imports no JAX

    statuses, failed = [], False
    for directory in args.dirs:
        try:
            statuses.append(run_status(directory))
        except ValueError as error:  # the other runs are still reported
            failed = True
            _fail(args, error, EXIT_USAGE)
            continue
        if not args.json:
            print(describe(statuses[-1]), flush=True)
    if args.json:
        json.dump(finite_json(statuses), sys.stdout, indent=1)
        print()
    return EXIT_USAGE if failed else EXIT_OK


# -- helpers --------------------------------------------------------------------------------


def _check_run_dir(directory) -> None:
    from stso_jax.training.run_config import RunConfig  # on use: --help imports none
    from stso_jax.training.run_dir import RunDirectory

    run_dir = RunDirectory(directory)
    path = run_dir.config
    if not path.is_file():
        raise UsageError(run_dir.not_a_run())
    if _problem_inputs(lambda: RunConfig.load(path)).problem is None:
        raise UsageError(_object_run(directory))


def _object_run(where) -> str:
    return (
        f"{where} is a run of a Problem object made in Python, which the command line cannot "
        "rebuild: use stso_jax.evaluate_run / plot_run / train(..., resume=True) with the same "
        "object, or train from a factory (stso train my_file.py:build)"
    )


def _default_dir(problem: str) -> str:
    tail = problem.rpartition(":")[2] if ":" in problem else problem
    stem = pathlib.Path(problem.rpartition(":")[0]).stem if ":" in problem else ""
    return f"{stem}-{tail}" if stem else tail


def _inputs(thunk):
    """``thunk()``, its ``ValueError`` bad input (exit status 2)."""
    with _checks.as_input_error():
        return thunk()


def _devices_as_trained(run_dir) -> None:
    """Expose the CPU devices the run's ``stso train`` had (from its ``config.json``), before
    JAX starts: an evaluation split over another count sums in another order, and ``stso
    plot`` (or ``stso eval --seed 0``) would not write the numbers the training's own
    evaluation wrote."""
    from stso_jax.training.run_config import RunConfig  # on use: --help imports none

    try:
        train = RunConfig.load(pathlib.Path(run_dir) / "config.json").train
    except (OSError, ValueError):
        return  # the command itself names what is wrong with the run
    try:  # the count the last session used (config.json's may say "as many as divide")
        used = json.loads((pathlib.Path(run_dir) / "summary.json").read_text()).get("devices")
    except (OSError, ValueError, AttributeError):
        used = None
    devices = _engine("stso_jax.training.devices")
    try:
        count = used if isinstance(used, int) and not isinstance(used, bool) else train.devices
        devices.configure_devices(train.rollouts, count)
    except ValueError:  # trained on more cores than this machine has: one per core
        devices.configure_devices(train.rollouts)


def _trained(out, iterations: int) -> bool:
    """Whether ``iterations`` are all the run ``out`` was configured for (what is left of it is
    its evaluation: stso plot, not a resume)."""
    from stso_jax.training.run_config import RunConfig  # on use: --help imports none

    try:
        return iterations >= RunConfig.load(pathlib.Path(out) / "config.json").train.iterations
    except (OSError, ValueError):
        return False


def _stopped_at_once(args, error: KeyboardInterrupt) -> str:
    """What a command stopped at once (by a second signal, or one while it loaded the engine)
    leaves: for ``train``, the run's newest checkpoint and the command that goes on from it."""
    out = getattr(args, "run_directory", None)
    if isinstance(error, _StoppedStarting) or (args.command == "train" and out is None):
        return "interrupted while starting; nothing was written"  # before train() ran
    if out is None:
        if args.command == "eval":
            return "interrupted; an evaluation is written only once complete (both files or none)"
        return "interrupted"
    from stso_jax.training.run_dir import RunDirectory  # on use: --help imports none

    run = RunDirectory(out)
    if not run.config.is_file():  # stopped while the run was being set up
        return "interrupted before the run started; nothing was written"
    steps = run.checkpoint_steps()
    if not steps:
        return f"interrupted at once; {out} holds no checkpoint yet"
    then = f"stso plot {out}" if _trained(out, steps[-1]) else f"stso train --resume {out}"
    return f"interrupted at once; checkpoint {steps[-1]} in {out} is kept; continue with: {then}"


def _fail(args, error, status: int, prefix: str = "") -> int:
    text = " ".join(str(error).split())
    if status == EXIT_INTERRUPTED:
        print(f"stso {args.command}: {text}", file=sys.stderr)
    else:
        print(f"stso {args.command}: error: {prefix}{text}", file=sys.stderr)
    return status


_WARNED: set[str] = set()


def _warning_line(message, category, filename, lineno, file=None, line=None) -> None:
    """One line per warning, each text once per command (a stored config read twice warns
    twice)."""
    text = " ".join(str(message).split())
    if text in _WARNED:
        return
    _WARNED.add(text)
    try:
        print(f"stso: warning: {text}", file=sys.stderr)
    except OSError:
        pass


def _quiet_unraisable(unraisable) -> None:
    """Drop the "Exception ignored in <coroutine>" reports of orbax's reader threads after a
    damaged checkpoint was read (the library has reported that in one line); anything else
    goes to Python's default hook."""
    if unraisable.object is None or type(unraisable.object).__name__ == "coroutine":
        return
    sys.__unraisablehook__(unraisable)


def _show_value(value) -> str:
    try:
        return json.dumps(value)
    except TypeError:
        return repr(value)


def _positions(positions) -> str:
    """``0.250, 0.750`` (1D) or ``(0.250, 0.500), ...`` (2D, 3D) of ``(N, ndim)`` positions."""
    return ", ".join(
        "(" + ", ".join(f"{c:.3f}" for c in p) + ")" if len(p) > 1 else f"{p[0]:.3f}"
        for p in positions
    )


def _print_gaps(gaps: dict) -> None:
    """The gaps as ``stso eval --baseline lqr`` prints them: the paired estimates (from the
    per-rollout differences to the LQR on the same noise), so the LQR's own Monte Carlo mean
    is printed beside its exact value, from which a reader's ratio would differ."""
    positions = _positions(sorted(gaps["lq_codesign_node_position"]))
    policy = _percent(gaps["policy_gap_paired"], gaps["policy_gap_paired_se"])
    design = _percent(gaps["design_gap_paired"], gaps["design_gap_paired_se"])
    nodes = _percent(gaps["design_gap_nodes_paired"], gaps["design_gap_nodes_paired_se"])
    starts = gaps["lq_codesign_start_values"]
    # V* is the least value found: a layout on nodes below every start's end is that
    on_nodes = ", a layout on nodes" if gaps["lq_codesign_optimum"] < min(starts) else ""
    print(
        f"objective J + P/2 (mean ± standard error over {gaps['rollouts']} rollouts): trained "
        f"{gaps['objective_trained']:.4g} ± {gaps['objective_trained_se']:.2g}; the LQR at "
        f"these actuators {gaps['lq_optimum_monte_carlo']:.4g} ± "
        f"{gaps['lq_optimum_monte_carlo_se']:.2g} on the same noise, exactly "
        f"{gaps['lq_optimum']:.4g} (policy gap {policy}, paired); best LQ co-design found "
        f"({len(starts)} starts, {min(starts):.4g} to {max(starts):.4g}) "
        f"{gaps['lq_codesign_optimum']:.4g}{on_nodes} with actuators anywhere (design gap "
        f"{design}), "
        f"{gaps['lq_codesign_node_optimum']:.4g} with actuators on nodes, best found at "
        f"{positions} (design gap on nodes {nodes}); placement gap, exact: the best policy at "
        f"these actuators {_exact_percent(gaps['placement_gap'])} above the best layout's "
        f"({_exact_percent(gaps['placement_gap_nodes'])} above the best on nodes)"
    )


def _exact_percent(value: float) -> str:
    """``+0.01 %``: an exact gap to two decimals (round-off below them printed as 0, not -0)."""
    return f"{100 * value + 0.0:+.2f} %" if abs(value) >= 5e-5 else "+0.00 %"


def _percent(value: float, se: float) -> str:
    """``+4.200 % ± 0.043``: the standard error to two significant digits and the value to
    as many decimals (at least one), so that a small error (paired gaps are often hundredths
    of a percent) neither prints as 0.0 nor hides the value's own digits."""
    value, se = 100 * value, 100 * se
    decimals = 1
    if se > 0 and math.isfinite(se):
        decimals = min(6, max(1, 1 - math.floor(math.log10(se))))
    return f"{value:+.{decimals}f} % ± {se:.{decimals}f}"


def _number(value) -> str:
    """A table cell: 4 significant digits, or "-" where a summary has no value."""
    return "-" if value is None else f"{value:.4g}"


def _print_comparison(comparison: dict) -> None:
    common = comparison["mode"] == "common_noise"
    if common:
        print(
            f"every run's latest design on {comparison['rollouts']} rollouts of common noise "
            f"(evaluation stream {comparison['eval_seed']} of seed 0); the first is the reference"
        )
    else:
        print(
            "each run's held-out evaluation from its summary, on its own seed's noise (runs "
            "of one seed share it, but no paired errors are formed; --rollouts R compares on "
            "common noise, paired)"
        )
    header = ["run", "iterations", "estimator", "seed", "ratio", "J controlled ± sd"]
    header += ["effort P", "J + P/2"]
    header += ["J vs first ± se", "J + P/2 vs first ± se"] if common else ["train s"]
    rows = []
    for row in comparison["runs"]:
        cells = [
            row["path"],
            str(row["iterations"]),
            row["estimator"],
            str(row["seed"]),
            f"{row['state_cost_ratio']:.4f}",
            f"{row['state_cost_controlled_mean']:.4g} ± {row['state_cost_controlled_std']:.3g}",
            _number(row["control_effort_mean"]),
            _number(row["objective_mean"]),
        ]
        if common:
            for key in ("relative_to_first", "objective_relative_to_first"):
                cells.append(f"{100 * row[key]:+.2f} % ± {100 * row[f'{key}_se']:.2f}")
        else:
            seconds = row.get("train_seconds")
            cells.append("" if seconds is None else f"{seconds:.3g}")
        rows.append(cells)
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    for cells in [header, *rows]:
        print("  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip())
    unfinished = [
        f"{row['path']} ({row['status']})"
        for row in comparison["runs"]
        if row.get("status") not in (None, "completed")
    ]
    if unfinished:
        print(f"not completed: {'; '.join(unfinished)}")
    differ = comparison.get("config_differences") or {}
    if differ:
        fields = "; ".join(
            f"{name} ({', '.join(_show_value(v) for v in values)})"
            for name, values in differ.items()
        )
        print(f"the runs' configs differ in: {fields}")


def _print_summary(summary: dict) -> None:
    n = summary["eval_rollouts"]
    print(
        f"held-out state cost, mean ± standard deviation over {n} rollouts (evaluation seed "
        f"{summary['eval_seed']}): "
        f"controlled {summary['state_cost_controlled_mean']:.4g} "
        f"± {summary['state_cost_controlled_std']:.3g}, uncontrolled "
        f"{summary['state_cost_uncontrolled_mean']:.4g} "
        f"± {summary['state_cost_uncontrolled_std']:.3g} "
        f"(ratio {summary['state_cost_ratio']:.3f})"
    )
    positions = _positions(summary["actuator_positions"])
    print(
        f"control effort {summary['control_effort_mean']:.4g}; actuators at {positions} "
        f"after {summary['iterations']} iterations ({summary['estimator']})"
    )
    skipped = summary.get("skipped_updates", 0)  # every intervention, the undone ones too
    if skipped:
        print(
            f"the guard intervened in {skipped} of the {summary['iterations']} updates "
            f"({summary.get('undone_updates', 0)} undone for bad rollouts; metrics.csv "
            "columns skipped, undone; docs/reliability.md): many mean the learning rates or "
            "the problem's dt are too large"
        )
    clipped = summary.get("clipped_updates", 0)
    if clipped:
        applied = summary["iterations"] - summary.get("skipped_updates", 0)
        print(
            f"grad_clip scaled the gradient down in {clipped} of the {applied} applied "
            "updates (metrics.csv: grad_clip_scale below 1 where skipped is 0)"
        )


if __name__ == "__main__":
    sys.exit(main())
