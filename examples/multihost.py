"""heat1d trained by several processes at once (multi-controller JAX), each on its rollouts.

Every process runs this same script. ``jax.distributed.initialize`` joins them; then
``jax.devices()`` lists the devices of all processes, the update's rollout mesh spans them, and
the Gibbs weights and the gradient are reduced over all rollouts (gloo collectives on CPUs,
NCCL on GPUs). All processes feed the same seed-derived design and keys; the jitted update makes
them global, replicated arrays, and returns replicated results that every process can read.

Two processes on this machine (one command; it starts both and waits)::

    python examples/multihost.py --launch 2 --iterations 50

The same by hand, one line per process (on several hosts: the coordinator is host 0's
address and a free port, each host gets its own ``--process-id``)::

    python examples/multihost.py --coordinator 127.0.0.1:12355 --num-processes 2 --process-id 0 &
    python examples/multihost.py --coordinator 127.0.0.1:12355 --num-processes 2 --process-id 1

Under SLURM, Open MPI or on Cloud TPU, ``--auto`` calls ``jax.distributed.initialize()`` with
no arguments and JAX reads the cluster from the environment.
"""

import argparse
import socket
import subprocess
import sys


def parse_args():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--launch", type=int, metavar="P", help="start P local processes")
    parser.add_argument("--coordinator", metavar="HOST:PORT", help="process 0's address")
    parser.add_argument("--num-processes", type=int)
    parser.add_argument("--process-id", type=int)
    parser.add_argument("--auto", action="store_true", help="detect the cluster (SLURM, MPI)")
    parser.add_argument("--local-devices", type=int, default=1, help="CPU devices per process")
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--rollouts", type=int, default=200)
    return parser.parse_args()


def launch(args) -> int:
    """Run this script as ``args.launch`` processes on localhost; the worst exit status."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    common = [
        sys.executable, __file__, "--coordinator", f"127.0.0.1:{port}",
        "--num-processes", str(args.launch), "--local-devices", str(args.local_devices),
        "--iterations", str(args.iterations), "--rollouts", str(args.rollouts),
    ]  # fmt: skip
    procs = [subprocess.Popen([*common, "--process-id", str(i)]) for i in range(args.launch)]
    return max(p.wait() for p in procs)


def train(args):
    import jax

    from stso_jax.sharding import configure_cpu_devices

    # Before any other JAX call: the CPU device count, then joining the other processes.
    configure_cpu_devices(args.local_devices)
    if args.auto:
        jax.distributed.initialize()
    else:
        jax.distributed.initialize(
            coordinator_address=args.coordinator,
            num_processes=args.num_processes,
            process_id=args.process_id,
        )

    import jax.numpy as jnp

    import stso_jax as stso
    from stso_jax import problems
    from stso_jax.sharding import replicated, rollout_mesh

    lead = jax.process_index() == 0
    mesh = rollout_mesh()  # every device of every process
    if lead:
        print(f"{jax.process_count()} processes, {mesh.size} devices, {args.rollouts} rollouts")

    problem = problems.build("heat1d")
    key_init, key_train, key_eval = jax.random.split(jax.random.key(0), 3)
    design = problem.init_design(key_init)  # the same on every process (same key)
    optimizer = stso.make_optimizer(problem.grid, stso.OptimizerConfig(position_lr=1e-2))
    update = stso.make_update(problem, optimizer, n_rollouts=args.rollouts)
    state = optimizer.init(design)
    for i in range(args.iterations):
        design, state, metrics = update(design, state, jax.random.fold_in(key_train, i))
        if lead and i % 10 == 0:
            print(
                f"{i:4d}  state cost {float(metrics['state_cost_mean']):8.2f}"
                f"  ess {float(metrics['ess']):5.1f}"
            )

    n_held_out = mesh.size * -(-1000 // mesh.size)  # >= 1000, divisible over the devices
    held_out = jax.jit(
        lambda d, k: jnp.mean(stso.batch_rollout(problem, d, k, n_held_out, mesh=mesh).state_cost),
        out_shardings=replicated(mesh),
    )
    cost = float(held_out(design, key_eval))
    if lead:
        positions = jax.device_get(design["actuators"]["position"])[:, 0]
        print(f"held-out state cost {cost:.1f}; actuator positions {positions.round(3)}")


def main():
    args = parse_args()
    if args.launch:
        sys.exit(launch(args))
    if not args.auto and None in (args.coordinator, args.num_processes, args.process_id):
        sys.exit("give --launch P, --auto, or --coordinator, --num-processes and --process-id")
    train(args)


if __name__ == "__main__":
    main()
