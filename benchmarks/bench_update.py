"""Time one jitted STSO update on a registered workload (a problem at its default config).

    python benchmarks/bench_update.py --workload heat1d
    python benchmarks/bench_update.py --workload heat1d --steps 1000 --remat off
    python benchmarks/bench_update.py --workload heat1d --devices 1 --baseline

Compile time is measured separately (``lower().compile()``); then one warm-up update and
``--repeats`` timed updates (each to ``block_until_ready``). FLOPs per update are counted by
XLA's cost analysis on fully unrolled one- and two-step programs (a ``scan`` body is counted
once, so ``flops = F(1) + (K - 1) (F(2) - F(1))`` for K steps; the update is affine in K).
``temp_mb`` is XLA's count of the compiled update's temporaries per device (docs/scaling.md).
The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import resource
import statistics
import time
import types

from stso_jax.config import DEFAULT_ESTIMATOR, ESTIMATORS, parse_assignment


def make_parser(description: str = __doc__.splitlines()[0]) -> argparse.ArgumentParser:
    """The workload flags (also used by ``profile_update.py``)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--workload", default="heat1d", help="a registered problem name")
    parser.add_argument("--estimator", default=DEFAULT_ESTIMATOR, choices=ESTIMATORS)
    parser.add_argument("--rollouts", type=int, default=None, help="default: the problem's")
    parser.add_argument("--steps", type=int, default=None, help="horizon in steps (keeps dt)")
    parser.add_argument("--remat", choices=("on", "off"), default="on")
    parser.add_argument(
        "--devices",
        type=int,
        default=None,
        help="CPU devices to split rollouts over (default: one per core)",
    )
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a problem config field (VALUE as JSON, else a string)",
    )
    parser.add_argument("--no-flops", action="store_true", help="skip the FLOP count")
    parser.add_argument(
        "--baseline",
        action="store_true",
        help="also time a plain JAX version (jax.random noise, no remat, one device; heat1d only)",
    )
    return parser


def parse_args(argv=None):
    return make_parser().parse_args(argv)


def setup(args):
    """Devices, problem and jitted update of the workload ``args`` names (parsed flags).

    Returns a namespace with ``entry``, ``config``, ``problem``, ``n_rollouts``, ``n_devices``,
    ``cores``, ``remat``, ``build_update`` (``(problem, devices, unroll) -> (optimizer,
    jitted update)``), ``update`` and its inputs ``design``, ``opt_state``, ``key``.
    """
    from stso_jax.sharding import configure_cpu_devices

    cores = os.cpu_count() or 1
    n_devices = configure_cpu_devices(args.devices if args.devices else cores)

    import jax

    import stso_jax as stso
    from stso_jax import problems

    entry = problems.get(args.workload)
    overrides = dict(parse_assignment(item) for item in args.set)
    config = entry.config_type(**overrides)
    if args.steps is not None:
        config = dataclasses.replace(config, horizon=args.steps * config.dt)
    n_rollouts = args.rollouts or entry.train_defaults.get("rollouts", 100)
    if n_rollouts % n_devices:
        n_devices = 1
    problem = entry.build(config)
    remat = args.remat == "on"

    def build_update(problem, devices, unroll=1):
        optimizer = stso.make_optimizer(problem.grid, stso.OptimizerConfig())
        update = stso.make_update(
            problem,
            optimizer,
            n_rollouts=n_rollouts,
            estimator=args.estimator,
            remat=remat,
            unroll=unroll,
            devices=devices,
            jit=False,
        )
        return optimizer, jax.jit(update)

    key = jax.random.key(0)
    design = problem.init_design(key)
    optimizer, update = build_update(problem, n_devices)
    return types.SimpleNamespace(
        entry=entry,
        config=config,
        problem=problem,
        n_rollouts=n_rollouts,
        n_devices=n_devices,
        cores=cores,
        remat=remat,
        build_update=build_update,
        update=update,
        design=design,
        opt_state=optimizer.init(design),
        key=key,
    )


def main(argv=None):
    args = parse_args(argv)
    work = setup(args)
    import jax

    design, opt_state, key, update = work.design, work.opt_state, work.key, work.update

    start = time.perf_counter()
    compiled = update.lower(design, opt_state, key).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(design, opt_state, key))  # warm-up
    times = []
    for i in range(args.repeats):
        key_i = jax.random.fold_in(key, i)
        start = time.perf_counter()
        jax.block_until_ready(compiled(design, opt_state, key_i))
        times.append(time.perf_counter() - start)

    flops = None if args.no_flops else count_flops(work.entry, work.config, work.build_update, key)
    result = {
        "workload": args.workload,
        "estimator": args.estimator,
        "median_ms": 1e3 * statistics.median(times),
        "min_ms": 1e3 * min(times),
        "compile_s": compile_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "temp_mb": temp_mb(compiled),
        "flops": flops,
        "repeats": args.repeats,
        "rollouts": work.n_rollouts,
        "steps": work.problem.n_steps,
        "remat": work.remat,
        "devices": work.n_devices,
        "cores": work.cores,
        "machine": f"{platform.processor() or platform.machine()} ({work.cores} cores)",
        "cpu": cpu_model(),
        "jax": jax.__version__,
        "dtype": str(jax.numpy.zeros(()).dtype),
    }
    if args.baseline:
        if args.workload != "heat1d":
            raise SystemExit("--baseline is implemented for the heat1d workload only")
        from plain_heat1d import time_plain_update

        result["baseline_median_ms"] = time_plain_update(work.config, work.n_rollouts, args.repeats)
    print(json.dumps(result))


def temp_mb(compiled) -> float | None:
    """XLA's memory analysis of the compiled update: its temporaries on one device in MB (10^6
    bytes), i.e. what the backward pass keeps of that device's rollouts (the rematerialised
    steps' residuals) plus scratch. None where the backend gives no analysis."""
    analysis = compiled.memory_analysis()
    return None if analysis is None else analysis.temp_size_in_bytes / 1e6


def cpu_model() -> str | None:
    """The CPU's model name from Linux's ``/proc/cpuinfo`` (None elsewhere; ``machine`` still
    names the architecture): timings of different CPU models are not comparable."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def count_flops(entry, config, build_update, key):
    """XLA's FLOP count of one update, from unrolled 1- and 2-step programs (see module doc)."""

    counts = []
    for steps in (1, 2):
        small = entry.build(dataclasses.replace(config, horizon=steps * config.dt))
        optimizer, update = build_update(small, 1, unroll=steps)
        design = small.init_design(key)
        analysis = update.lower(design, optimizer.init(design), key).compile().cost_analysis()
        if isinstance(analysis, list):
            analysis = analysis[0]
        counts.append(float(analysis["flops"]))
    n_steps = entry.build(config).n_steps
    return counts[0] + (n_steps - 1) * (counts[1] - counts[0])


if __name__ == "__main__":
    main()
