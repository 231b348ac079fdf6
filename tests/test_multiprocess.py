"""Multi-controller JAX: two processes on localhost compute the same update as one process.

Each worker (this file run as a script) joins a local coordinator with
``jax.distributed.initialize``, exposes 2 CPU devices, and runs one jitted update over the
global 4-device mesh; the Gibbs weights and the gradient are reduced across both processes by
XLA's collectives (gloo on CPU). This pytest process computes the reference on one device.
"""

import socket
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import small_heat_problem
from jax.scipy.special import logsumexp

import stso_jax as stso

N_PROCESSES = 2
LOCAL_DEVICES = 2
N_ROLLOUTS = 16
ESTIMATORS = ("pathwise", "likelihood_ratio")  # the two estimators whose weights are data
# Same float32 argument as in test_sharding.py: reassociated sums over 16 rollouts with up to
# ~100x cancellation give <~ 1e-4 of a leaf's largest entry.
REL_TOL = 1e-4


def _problem():
    return small_heat_problem(n_points=12, dt=0.05, horizon=0.3, rho=1.0, gain=3.0, kappa=5.0)


def _one_update(estimator, devices):
    problem = _problem()
    optimizer = stso.make_optimizer(problem.grid, stso.OptimizerConfig())
    design = problem.init_design(jax.random.key(0))
    update = stso.make_update(
        problem, optimizer, n_rollouts=N_ROLLOUTS, estimator=estimator, devices=devices
    )
    return update(design, optimizer.init(design), jax.random.key(1))


def _worker(process_id, port, out_path):
    from stso_jax.sharding import configure_cpu_devices, rollout_mesh

    configure_cpu_devices(LOCAL_DEVICES)
    jax.distributed.initialize(
        coordinator_address=f"127.0.0.1:{port}",
        num_processes=N_PROCESSES,
        process_id=process_id,
        initialization_timeout=60,
    )
    results = {
        "process_count": np.asarray(jax.process_count()),
        "n_devices": np.asarray(len(jax.devices())),
    }
    try:
        rollout_mesh(1)
        results["odd_count_message"] = np.asarray("")
    except ValueError as error:
        results["odd_count_message"] = np.asarray(str(error))
    for estimator in ESTIMATORS:
        out = _one_update(estimator, devices=None)  # all 4 devices of both processes
        for i, leaf in enumerate(jax.tree.leaves(out)):
            results[f"{estimator}_{i}"] = np.asarray(leaf)  # fully replicated: readable here
    np.savez(out_path, **results)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def workers(tmp_path_factory):
    folder = tmp_path_factory.mktemp("multiprocess")
    port = _free_port()
    procs = [
        subprocess.Popen(
            [sys.executable, __file__, str(i), str(port), str(folder / f"{i}.npz")],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=Path(__file__).parent,
        )
        for i in range(N_PROCESSES)
    ]
    logs = []
    try:
        for proc in procs:
            logs.append(proc.communicate(timeout=180)[0])
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    for proc, log in zip(procs, logs):
        assert proc.returncode == 0, log[-4000:]
    results = []
    for i in range(N_PROCESSES):
        with np.load(folder / f"{i}.npz") as data:
            results.append(dict(data))
    return results


@pytest.mark.slow
def test_processes_joined_one_global_mesh(workers):
    for result in workers:
        assert int(result["process_count"]) == N_PROCESSES
        assert int(result["n_devices"]) == N_PROCESSES * LOCAL_DEVICES
        assert str(result["odd_count_message"]) == (
            f"devices must be a multiple of the number of processes ({N_PROCESSES}), got 1"
        )


@pytest.mark.slow
@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_two_processes_compute_the_one_process_update(workers, estimator):
    reference = [
        np.asarray(leaf, np.float64) for leaf in jax.tree.leaves(_one_update(estimator, 1))
    ]
    for result in workers:
        for i, one in enumerate(reference):
            got = result[f"{estimator}_{i}"].astype(np.float64)
            np.testing.assert_allclose(
                got, one, rtol=0, atol=REL_TOL * np.max(np.abs(one)), err_msg=f"leaf {i}"
            )


@pytest.mark.slow
def test_per_process_normalisation_would_be_caught():
    """Power of the check above: process p holds rollouts 8p .. 8p+7, and their total Gibbs
    weight is far from 1/2, so weights normalised per process would change the update by far
    more than REL_TOL."""
    problem = _problem()
    design = problem.init_design(jax.random.key(0))
    log_w = np.asarray(
        stso.log_weights(stso.batch_rollout(problem, design, jax.random.key(1), N_ROLLOUTS), 1.0),
        np.float64,
    )
    blocks = log_w.reshape(N_PROCESSES, -1)
    mass = np.exp(logsumexp(blocks, axis=1) - logsumexp(log_w))
    assert np.max(np.abs(mass * N_PROCESSES - 1)) > 0.1


if __name__ == "__main__":
    _worker(int(sys.argv[1]), int(sys.argv[2]), sys.argv[3])
