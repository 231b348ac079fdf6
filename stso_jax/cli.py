"""The ``stso`` command: list problems, train, evaluate and plot runs.

    stso list
    stso train PROBLEM [--iterations N] [--rollouts R] [--seed S] [--out DIR]
                       [--estimator pathwise|likelihood_ratio|naive|direct]
                       [--snap virtual|round|none] [--set FIELD=VALUE ...] [--devices N]
                       [--config FILE] [--resume DIR] [--force] [--no-eval] [--no-plot] [--quiet]
    stso eval DIR [--rollouts R] [--seed S] [--checkpoint latest|best|STEP]
    stso plot DIR

Every field of the problem's config and of TrainConfig is settable with ``--set FIELD=VALUE``
(VALUE is read as JSON, else taken as a string; lists become tuples). An invalid value exits
with status 2 and one line naming the field and its allowed range. Exit status: 0 done,
1 stopped on a NaN/Inf, 2 bad input, 130 interrupted by Ctrl-C or SIGTERM (a checkpoint is
saved; continue with ``--resume DIR``).
"""

from __future__ import annotations

import argparse
import pathlib
import signal
import sys

EXIT_OK, EXIT_NON_FINITE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """Bad input: printed as one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="stso", description="Stochastic spatio-temporal optimisation of SPDE control."
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    commands.add_parser("list", help="the registered problems")

    train = commands.add_parser("train", help="train a problem into a run directory")
    train.add_argument("problem", nargs="?", help="registered problem name (see stso list)")
    for flag in ("iterations", "rollouts", "seed", "estimator", "snap", "devices"):
        train.add_argument(f"--{flag}", metavar=flag.upper(), help=f"sets {flag}")
    train.add_argument("--out", metavar="DIR", help="run directory (default runs/PROBLEM)")
    train.add_argument(
        "--set",
        dest="assignments",
        action="append",
        nargs="+",
        default=[],
        metavar="FIELD=VALUE",
        help="set any problem or training config field (VALUE as JSON)",
    )
    train.add_argument("--config", metavar="FILE", help="a run's config.json to start from")
    train.add_argument("--resume", metavar="DIR", help="continue the run in DIR")
    train.add_argument("--force", action="store_true", help="overwrite an existing run")
    train.add_argument("--no-eval", action="store_true", help="skip evaluation and figures")
    train.add_argument("--no-plot", action="store_true", help="skip the figures")
    train.add_argument("--quiet", action="store_true", help="no progress bar")

    evaluate = commands.add_parser("eval", help="evaluate a run on fresh noise")
    evaluate.add_argument("dir", metavar="DIR")
    evaluate.add_argument("--rollouts", metavar="R", help="default: the run's eval_rollouts")
    evaluate.add_argument("--seed", metavar="S", default="0", help="evaluation noise stream")
    evaluate.add_argument("--checkpoint", default="latest", help="latest, best or a step")

    plot = commands.add_parser("plot", help="draw a run's figures into DIR/figures")
    plot.add_argument("dir", metavar="DIR")
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return {"list": cmd_list, "train": cmd_train, "eval": cmd_eval, "plot": cmd_plot}[
            args.command
        ](args)
    except (UsageError, ValueError) as error:
        print(f"stso {args.command}: error: {_one_line(error)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"stso {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def cmd_list(args) -> int:
    from stso_jax import problems

    names = problems.names()
    width = max((len(n) for n in names), default=0)
    for name in names:
        print(f"{name:<{width}}  {problems.get(name).description}")
    return EXIT_OK


def cmd_train(args) -> int:
    from stso_jax.config import RunConfig, parse_assignment
    from stso_jax.training.devices import configure_devices
    from stso_jax.training.run import resumed_config

    overrides = {}
    for flag in ("iterations", "rollouts", "seed", "estimator", "snap", "devices"):
        value = getattr(args, flag)
        if value is not None:
            overrides[flag] = parse_assignment(f"{flag}={value}")[1]
    for group in args.assignments:
        for item in group:
            field, value = parse_assignment(item)
            overrides[field] = value

    if args.resume is not None:
        if args.force:
            raise UsageError("--resume and --force exclude each other")
        if args.out is not None and pathlib.Path(args.out) != pathlib.Path(args.resume):
            raise UsageError("--out must be the --resume directory (or left out)")
        if args.config is not None:
            raise UsageError("--config cannot be combined with --resume (the run has its own)")
        out = pathlib.Path(args.resume)
        stored = out / "config.json"
        if not stored.exists():
            raise UsageError(f"cannot resume: {stored} does not exist")
        run_config = resumed_config(RunConfig.load(stored), args.problem, overrides)
    else:
        if args.config is not None:
            run_config = RunConfig.load(args.config)
            if args.problem is not None and args.problem != run_config.problem:
                raise UsageError(
                    f"problem {args.problem!r} differs from {run_config.problem!r} in {args.config}"
                )
        elif args.problem is None:
            raise UsageError("train needs a PROBLEM (see stso list) or --config FILE")
        else:
            run_config = RunConfig.default(args.problem)
        run_config = run_config.with_overrides(overrides)
        out = pathlib.Path(args.out or f"runs/{run_config.problem}")
        from stso_jax.training.run_dir import RunDirectory

        RunDirectory(out).prepare(force=args.force)  # refuse before any compilation

    configure_devices(run_config.train.rollouts, run_config.train.devices)
    from stso_jax.training.run import train

    # SIGTERM (a scheduler's preemption, `kill`) is handled like Ctrl-C: checkpoint, exit 130
    signal.signal(signal.SIGTERM, _interrupt)

    options = dict(
        out=out,
        progress=not args.quiet,
        evaluate_after=not args.no_eval,
        plot=not (args.no_plot or args.no_eval),
    )
    if args.resume is not None:
        result = train(
            run_config.problem, resume=True, iterations=run_config.train.iterations, **options
        )
    else:
        result = train(
            run_config.problem,
            run_config.train,
            problem_config=run_config.problem_config,
            force=args.force,
            **options,
        )
    if result.status == "interrupted":
        print(f"stso train: {result.message}; continue with: stso train --resume {out}")
        return EXIT_INTERRUPTED
    if result.status == "non_finite":
        print(f"stso train: error: {result.message}", file=sys.stderr)
        return EXIT_NON_FINITE
    print(f"stso train: {result.message}; run directory {out}")
    if result.summary is not None:
        _print_summary(result.summary)
    return EXIT_OK


def cmd_eval(args) -> int:
    from stso_jax import _checks
    from stso_jax.config import parse_assignment
    from stso_jax.training.devices import configure_devices
    from stso_jax.training.run import evaluate_run

    rollouts = None
    if args.rollouts is not None:
        rollouts = _checks.positive_int("rollouts", parse_assignment(f"r={args.rollouts}")[1])
    seed = _checks.positive_int("seed", parse_assignment(f"s={args.seed}")[1], minimum=0)
    checkpoint = args.checkpoint
    if checkpoint not in ("latest", "best"):
        checkpoint = _checks.positive_int("checkpoint", parse_assignment(f"c={checkpoint}")[1], 0)
    from stso_jax.config import RunConfig

    run_config = _load_config(args.dir, RunConfig)
    configure_devices(rollouts or run_config.train.eval_rollouts, run_config.train.devices)
    summary = evaluate_run(args.dir, rollouts=rollouts, seed=seed, checkpoint=checkpoint)
    _print_summary(summary)
    return EXIT_OK


def cmd_plot(args) -> int:
    from stso_jax.config import RunConfig
    from stso_jax.training.devices import configure_devices

    run_config = _load_config(args.dir, RunConfig)
    configure_devices(run_config.train.eval_rollouts, run_config.train.devices)
    from stso_jax.plotting import plot_run

    for path in plot_run(args.dir):
        print(path)
    return EXIT_OK


def _load_config(directory, run_config_type):
    path = pathlib.Path(directory) / "config.json"
    if not path.exists():
        raise UsageError(f"{directory} is not a run directory (no config.json)")
    return run_config_type.load(path)


def _print_summary(summary: dict) -> None:
    n = summary["eval_rollouts"]
    print(
        f"held-out state cost over {n} rollouts (evaluation seed {summary['eval_seed']}): "
        f"controlled {summary['state_cost_controlled_mean']:.4g} "
        f"± {summary['state_cost_controlled_std']:.3g}, uncontrolled "
        f"{summary['state_cost_uncontrolled_mean']:.4g} "
        f"± {summary['state_cost_uncontrolled_std']:.3g} "
        f"(ratio {summary['state_cost_ratio']:.3f})"
    )
    positions = ", ".join(
        "(" + ", ".join(f"{c:.3f}" for c in p) + ")" if len(p) > 1 else f"{p[0]:.3f}"
        for p in summary["actuator_positions"]
    )
    print(
        f"control effort {summary['control_effort_mean']:.4g}; actuators at {positions} "
        f"after {summary['iterations']} iterations ({summary['estimator']})"
    )


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def _one_line(error: Exception) -> str:
    return " ".join(str(error).split())


if __name__ == "__main__":
    sys.exit(main())
