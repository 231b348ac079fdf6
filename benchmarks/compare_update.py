"""Time two variants of one workload's update alternately, so both see the same machine load.

    python benchmarks/compare_update.py --workload heat2d --set n=64 \\
        --a solver=separable --b solver=spectral

The workload flags are those of ``benchmarks/bench_update.py`` (``--set`` applies to both
variants); ``--a`` and ``--b`` add each variant's own config fields (``FIELD=VALUE``, repeatable).
Both updates are compiled first, then timed in turns ``a, b, a, b, ...`` (``--repeats`` pairs,
each call to ``block_until_ready``). On a machine shared with other jobs the medians of
separate runs drift with the load of the minute; the median of the per-pair ratios ``b / a``
does much less. The last line printed is one JSON object.
"""

from __future__ import annotations

import copy
import json
import pathlib
import statistics
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).parent))

from bench_update import cpu_model, make_parser, setup  # noqa: E402


def main(argv=None):
    parser = make_parser(__doc__.splitlines()[0])
    parser.add_argument("--a", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--b", action="append", default=[], metavar="FIELD=VALUE")
    args = parser.parse_args(argv)
    variants = {}
    for name in ("a", "b"):
        variant = copy.copy(args)
        variant.set = list(args.set) + list(getattr(args, name))
        variants[name] = variant
    import jax

    runs = {}
    for name, variant in variants.items():
        work = setup(variant)
        compiled = work.update.lower(work.design, work.opt_state, work.key).compile()
        jax.block_until_ready(compiled(work.design, work.opt_state, work.key))  # warm-up
        runs[name] = (compiled, work)
    times = {"a": [], "b": []}
    for i in range(args.repeats):
        for name, (compiled, work) in runs.items():
            key = jax.random.fold_in(work.key, i)
            start = time.perf_counter()
            jax.block_until_ready(compiled(work.design, work.opt_state, key))
            times[name].append(time.perf_counter() - start)
    ratios = [b / a for a, b in zip(times["a"], times["b"])]
    work = runs["a"][1]
    print(
        json.dumps(
            {
                "workload": args.workload,
                "set": args.set,
                "a": args.a,
                "b": args.b,
                "a_median_ms": 1e3 * statistics.median(times["a"]),
                "b_median_ms": 1e3 * statistics.median(times["b"]),
                "b_over_a_median": statistics.median(ratios),
                "repeats": args.repeats,
                "rollouts": work.n_rollouts,
                "steps": work.problem.n_steps,
                "devices": work.n_devices,
                "cores": work.cores,
                "cpu": cpu_model(),
                "jax": jax.__version__,
            }
        )
    )


if __name__ == "__main__":
    main()
