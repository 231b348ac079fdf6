"""Where an update's time goes: XLA:CPU op times of one workload, grouped by the part of a step.

    python benchmarks/profile_update.py --workload heat2d
    python benchmarks/profile_update.py --workload heat2d --top 20 --set 'solver="dense"'

The workload and flags are those of ``benchmarks/bench_update.py`` (same problem, update and
devices). After a warm-up, ``--repeats`` updates run under ``jax.profiler.trace``; each compiled
op (an XLA fusion, dot, copy, ...) is charged to a part by the named scope of its root
instruction, which the rollout step sets (``policy``, ``actuation``, ``noise``, ``dynamics``,
``cost``, ``girsanov``; ``collective`` for the cross-device reductions, mostly one device
waiting for the other; everything else, the loss, the optimizer and the scan's bookkeeping, is
``other``), and to a pass: ``forward``, or ``backward`` when autodiff transposed it (the
recomputation of a rematerialised step counts as backward). Times are summed over devices and
divided by the device count and the repeats: milliseconds of op time per device per update.
XLA:CPU runs independent ops of one device concurrently, so the shares are exact but their sum
can exceed the wall time of an update. The last line printed is one JSON object.
"""

from __future__ import annotations

import collections
import glob
import gzip
import json
import pathlib
import re
import sys
import tempfile

sys.path.insert(0, str(pathlib.Path(__file__).parent))

from bench_update import make_parser, setup  # noqa: E402

from stso_jax.rollouts import STEP_SCOPES as PARTS  # noqa: E402

# instructions whose time is that of the ops they contain (a while loop's is its body's)
_CONTAINERS = re.compile(r"^(while|conditional|call)(\.\d+)?$")
# the collectives' time is mostly one device waiting for the other
_COLLECTIVES = re.compile(r"^(all-gather|all-reduce|reduce-scatter|collective-permute|all-to-all)")


def parse_args(argv=None):
    parser = make_parser(__doc__.splitlines()[0])
    parser.add_argument("--top", type=int, default=0, help="also list the N slowest ops")
    return parser.parse_args(argv)


def op_metadata(hlo_text: str) -> dict[str, str]:
    """``{instruction name: op_name metadata ("" if none)}`` of a compiled module's text, less
    the instructions that only contain others."""
    instruction = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = ([^\n]*)", re.M)
    op_name = re.compile(r"metadata=\{op_name=\"([^\"]*)\"")
    metadata = {}
    for name, rest in instruction.findall(hlo_text):
        if not _CONTAINERS.match(name):
            found = op_name.search(rest)
            metadata[name] = found.group(1) if found else ""
    return metadata


def classify(name: str, op_name: str) -> tuple[str, str]:
    """``(part, pass)`` of the op ``name`` from its ``op_name`` metadata."""
    if _COLLECTIVES.match(name):
        return "collective", "forward"
    scopes = op_name.split("/")
    part = next((p for p in PARTS if p in scopes), "other")
    backward = "transpose(" in op_name or "rematted_computation" in op_name
    return part, "backward" if backward else "forward"


def op_times(trace_dir: str, ops) -> collections.Counter:
    """Total microseconds per op of ``ops`` (compiled instruction names) in the perfetto trace
    under ``trace_dir``; the host's dispatch and runtime events are left out."""
    (path,) = glob.glob(f"{trace_dir}/**/*.trace.json.gz", recursive=True)
    with gzip.open(path) as f:
        events = json.load(f)
    events = events["traceEvents"] if isinstance(events, dict) else events
    times = collections.Counter()
    for event in events:
        if event.get("ph") == "X" and event.get("name") in ops:
            times[event["name"]] += event.get("dur", 0)
    return times


def main(argv=None):
    args = parse_args(argv)
    work = setup(args)
    import jax

    compiled = work.update.lower(work.design, work.opt_state, work.key).compile()
    metadata = op_metadata(compiled.as_text())
    jax.block_until_ready(compiled(work.design, work.opt_state, work.key))  # warm-up
    with tempfile.TemporaryDirectory() as trace_dir:
        with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
            for i in range(args.repeats):
                key_i = jax.random.fold_in(work.key, i)
                jax.block_until_ready(compiled(work.design, work.opt_state, key_i))
        times = op_times(trace_dir, metadata)

    scale = 1e-3 / (args.repeats * work.n_devices)  # us summed -> ms per device per update
    by_part = collections.Counter()
    for name, us in times.items():
        by_part[classify(name, metadata[name])] += us * scale
    total = sum(by_part.values())
    print(
        f"{args.workload}: {work.n_rollouts} rollouts, {work.problem.n_steps} steps, "
        f"{work.n_devices} devices, estimator {args.estimator}, remat {work.remat}"
    )
    print(f"{'part':<10} {'forward ms':>11} {'backward ms':>12} {'share':>7}")
    for part in PARTS + ("collective", "other"):
        fwd, bwd = by_part[(part, "forward")], by_part[(part, "backward")]
        print(f"{part:<10} {fwd:11.1f} {bwd:12.1f} {(fwd + bwd) / total:7.1%}")
    if args.top:
        print(f"\nslowest {args.top} ops (ms per device per update, part, pass, op_name)")
        for name, us in times.most_common(args.top):
            op_name = metadata[name]
            part, pass_ = classify(name, op_name)
            print(f"{us * scale:8.2f}  {part:<9} {pass_:<8} {name}  {op_name[-90:]}")
    result = {
        "workload": args.workload,
        "estimator": args.estimator,
        "rollouts": work.n_rollouts,
        "steps": work.problem.n_steps,
        "devices": work.n_devices,
        "remat": work.remat,
        "op_ms_per_device": round(total, 2),
        "ms": {f"{part}/{pass_}": round(ms, 2) for (part, pass_), ms in sorted(by_part.items())},
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
