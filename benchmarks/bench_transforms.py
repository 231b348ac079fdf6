"""Time one axis transform of stso_jax.transforms by its FFT and by its matrix (a GEMM).

    python benchmarks/bench_transforms.py --boundary dirichlet --n 64 128 256 512 --rows 3200

Each transform acts on the last axis of a float32 ``(rows, n)`` array (``rows`` stands for the
other axes times the rollouts a device holds: 100 rollouts on 2 devices of a 64 x 64 field give
50 * 64 = 3200), jitted, forward and inverse; the median of ``--repeats`` calls, each to
``block_until_ready``. This is the measurement behind ``transforms.FFT_MIN_LENGTH``. One JSON
object per line.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax import transforms
from stso_jax.grid import BOUNDARIES


def median_ms(fn, x, repeats):
    fn = jax.jit(fn)
    jax.block_until_ready(fn(x))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(x))
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--boundary", default="dirichlet", choices=BOUNDARIES)
    parser.add_argument("--n", type=int, nargs="+", default=[64, 128, 256, 512, 1024])
    parser.add_argument("--rows", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args(argv)
    forward = transforms.FORWARD[args.boundary]
    inverse = transforms.INVERSE[args.boundary]
    for n in args.n:
        x = jnp.asarray(np.random.default_rng(0).normal(size=(args.rows, n)), jnp.float32)
        matrix = jnp.asarray(transforms.transform_matrix(n, args.boundary), jnp.float32)
        result = {
            "boundary": args.boundary,
            "n": n,
            "rows": args.rows,
            "fft_forward_ms": median_ms(forward, x, args.repeats),
            "fft_inverse_ms": median_ms(inverse, x, args.repeats),
            "matrix_forward_ms": median_ms(lambda v, m=matrix: v @ m, x, args.repeats),
            "matrix_inverse_ms": median_ms(lambda v, m=matrix: v @ m.T, x, args.repeats),
            "machine": f"{platform.processor() or platform.machine()}",
            "jax": jax.__version__,
        }
        print(json.dumps(result))


if __name__ == "__main__":
    main()
