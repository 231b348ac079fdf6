"""Update time against the number of devices the rollouts are split over (forced CPU devices).

    python benchmarks/bench_scaling.py                       # heat1d, 400 rollouts, 1 and 2 devices
    python benchmarks/bench_scaling.py --devices 1 2 4 --rounds 3 --set n_points=128

Each point is one run of ``benchmarks/bench_update.py --devices N --rollouts R`` in its own
process (the device count is fixed when JAX's backend starts); its last printed line, a JSON
object, gives the median update time. ``--rounds`` repeats the sweep, interleaving device
counts so that load from other processes hits each count alike, and reports the median over
rounds. Speed-up is ``t(n0) / t(N)`` for the smallest count ``n0`` (1 by default), efficiency
is speed-up * n0 / N; the speed-up of the fastest updates (min) is shown too, since it is the
least disturbed by other processes. The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys

from stso_jax.config import DEFAULT_ESTIMATOR, ESTIMATORS

BENCH_UPDATE = pathlib.Path(__file__).with_name("bench_update.py")


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workload", default="heat1d", help="a registered problem name")
    parser.add_argument("--rollouts", type=int, default=400)
    parser.add_argument("--devices", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--estimator", default=DEFAULT_ESTIMATOR, choices=ESTIMATORS)
    parser.add_argument("--repeats", type=int, default=30, help="timed updates per point")
    parser.add_argument("--rounds", type=int, default=1, help="sweeps over the device counts")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a problem config field (passed to bench_update.py)",
    )
    args = parser.parse_args(argv)
    for n in args.devices:
        if n < 1 or args.rollouts % n:
            parser.error(f"--devices {n} must be >= 1 and divide --rollouts {args.rollouts}")
    if args.rounds < 1 or args.repeats < 1:
        parser.error("--rounds and --repeats must be >= 1")
    return args


def run_point(args, n_devices: int) -> dict:
    """One ``bench_update.py`` run on ``n_devices`` forced CPU devices; its JSON result."""
    command = [
        sys.executable,
        str(BENCH_UPDATE),
        "--workload",
        args.workload,
        "--estimator",
        args.estimator,
        "--rollouts",
        str(args.rollouts),
        "--devices",
        str(n_devices),
        "--repeats",
        str(args.repeats),
        "--no-flops",
    ]
    for item in args.set:
        command += ["--set", item]
    proc = subprocess.run(command, capture_output=True, text=True, check=False)
    if proc.returncode:
        raise SystemExit(f"bench_update.py failed ({' '.join(command)}):\n{proc.stderr[-4000:]}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    if result["devices"] != n_devices:
        raise SystemExit(f"bench_update.py ran on {result['devices']} devices, not {n_devices}")
    return result


def main(argv=None):
    args = parse_args(argv)
    runs = {n: [] for n in args.devices}
    load_before = os.getloadavg()[0]
    for _ in range(args.rounds):
        for n in args.devices:
            runs[n].append(run_point(args, n))

    base = min(args.devices)
    median_ms = {n: statistics.median(r["median_ms"] for r in runs[n]) for n in args.devices}
    min_ms = {n: min(r["min_ms"] for r in runs[n]) for n in args.devices}
    rows = []
    for n in args.devices:
        speedup = median_ms[base] / median_ms[n]
        rows.append(
            {
                "devices": n,
                "median_ms": median_ms[n],
                "min_ms": min_ms[n],
                "compile_s": statistics.median(r["compile_s"] for r in runs[n]),
                "peak_rss_mb": max(r["peak_rss_mb"] for r in runs[n]),
                "speedup": speedup,
                "speedup_min": min_ms[base] / min_ms[n],
                "efficiency": speedup * base / n,
                "round_medians_ms": [r["median_ms"] for r in runs[n]],
            }
        )

    first = runs[base][0]
    print(
        f"{args.workload}: {args.rollouts} rollouts, {first['steps']} steps, "
        f"{args.estimator}, {first['machine']}, jax {first['jax']}, {first['dtype']}; "
        f"1-min load average {load_before:.1f} at start, {os.getloadavg()[0]:.1f} at end"
    )
    print(
        f"{'devices':>7} {'median ms':>10} {'min ms':>8} {'compile s':>10} "
        f"{'speed-up':>9} {'efficiency':>10} {'speed-up (min)':>15}"
    )
    for row in rows:
        print(
            f"{row['devices']:>7} {row['median_ms']:>10.1f} {row['min_ms']:>8.1f} "
            f"{row['compile_s']:>10.2f} {row['speedup']:>8.2f}x {row['efficiency']:>10.0%} "
            f"{row['speedup_min']:>14.2f}x"
        )
    print(
        json.dumps(
            {
                "workload": args.workload,
                "estimator": args.estimator,
                "rollouts": args.rollouts,
                "steps": first["steps"],
                "repeats": args.repeats,
                "rounds": args.rounds,
                "set": args.set,
                "machine": first["machine"],
                "cores": first["cores"],
                "jax": first["jax"],
                "dtype": first["dtype"],
                "load_avg_1min": [load_before, os.getloadavg()[0]],  # at start and end
                "results": rows,
            }
        )
    )


if __name__ == "__main__":
    main()
