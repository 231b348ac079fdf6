"""Rollouts sharded over devices: the same update and the same rollouts as on one device.

JAX fixes the number of host devices when its backend starts, and this pytest process already
has one, so everything that needs several devices runs once in a subprocess (this file run as a
script, with 4 CPU devices forced by ``configure_cpu_devices``) that saves its results to an
``.npz``; the tests below read it. The subprocess runs in float32, the library's default.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import small_heat_problem
from jax.scipy.special import logsumexp

import stso_jax as stso
from stso_jax.loss import girsanov_integrand
from stso_jax.sharding import configure_cpu_devices, rollout_mesh
from stso_jax.training.devices import available_cores, configure_devices

N_DEVICES = 4
N_ROLLOUTS = 16  # 4 per device
# float32 unit round-off is 6e-8. A gradient leaf is a sum over 16 rollouts whose terms are up
# to ~100x larger than the sum (the direct estimator's position gradient cancels that much), and
# sharding reassociates that sum and the log-sum-exp: |error| <~ 16 * 100 * 6e-8 ~ 1e-4 of the
# leaf's largest entry. Real sharding bugs (per-device weights, a lost reduction, permuted
# rollouts) change results by >= 1e-2 relative, which the checks below make sure of.
REL_TOL = 1e-4


def _problem():
    # rho = 1 with this cost spreads the Gibbs weights (ESS ~ 14 of 16) yet leaves the total
    # weight of each device's 4 rollouts far from 1/4 (checked in the normalisation test).
    return small_heat_problem(n_points=12, dt=0.05, horizon=0.3, rho=1.0, gain=3.0, kappa=5.0)


def _worker(out_path):
    """Runs in the subprocess: updates on 1 and 4 devices, rollouts on 1, 2 and 4 devices."""
    configure_cpu_devices(N_DEVICES)
    problem = _problem()
    optimizer = stso.make_optimizer(problem.grid, stso.OptimizerConfig())
    design = problem.init_design(jax.random.key(0))
    opt_state = optimizer.init(design)
    key = jax.random.key(1)
    results = {"n_devices": np.asarray(len(jax.devices()))}

    for estimator in stso.ESTIMATORS:
        for n in (1, N_DEVICES):
            update = stso.make_update(
                problem, optimizer, n_rollouts=N_ROLLOUTS, estimator=estimator, devices=n
            )
            out = update(design, opt_state, key)
            for i, leaf in enumerate(jax.tree.leaves(out)):
                results[f"update_{estimator}_{n}_{i}"] = np.asarray(leaf)
            metrics = out[2]
            for name in ("stso_loss", "ess", "max_weight"):
                results[f"metric_{estimator}_{n}_{name}"] = np.asarray(metrics[name])

    for n in (1, 2, N_DEVICES):
        mesh = rollout_mesh(n)
        batch = jax.jit(
            lambda d, k, mesh=mesh: stso.batch_rollout(
                problem, d, k, N_ROLLOUTS, mesh=mesh, options=stso.RolloutOptions(save_every=1)
            )
        )(design, key)
        results[f"states_{n}"] = np.asarray(batch.states)
        results[f"controls_{n}"] = np.asarray(batch.controls)
        if n == 1:
            results["log_w"] = np.asarray(stso.log_weights(batch, problem.rho))
            results["integrand"] = np.asarray(girsanov_integrand(batch, problem.rho))

    compile_events = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, duration, **kw: (
            compile_events.append(event) if event.startswith("/jax/core/compile") else None
        )
    )
    try:
        stso.make_update(problem, optimizer, n_rollouts=6, devices=N_DEVICES)
        message = ""
    except ValueError as error:
        message = str(error)
    results["not_divisible"] = np.asarray(
        json.dumps({"message": message, "compile_events": compile_events})
    )
    np.savez(out_path, **results)


@pytest.fixture(scope="module")
def sharded(tmp_path_factory):
    out = tmp_path_factory.mktemp("sharding") / "results.npz"
    proc = subprocess.run(
        [sys.executable, __file__, str(out)],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=Path(__file__).parent,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    with np.load(out) as data:
        return dict(data)


@pytest.mark.slow
def test_subprocess_had_four_devices(sharded):
    assert int(sharded["n_devices"]) == N_DEVICES


@pytest.mark.slow  # its fixture runs a four-device subprocess (25 s)
@pytest.mark.parametrize("estimator", stso.ESTIMATORS)
def test_update_on_four_devices_equals_one_device(sharded, estimator):
    """Design, optimizer state (Adam's moments hold the gradient: mu = 0.1 g) and metrics."""
    leaves = sorted(k for k in sharded if k.startswith(f"update_{estimator}_1_"))
    assert len(leaves) > 10
    for name in leaves:
        one = sharded[name].astype(np.float64)
        four = sharded[name.replace("_1_", f"_{N_DEVICES}_", 1)].astype(np.float64)
        scale = np.max(np.abs(one))
        np.testing.assert_allclose(four, one, rtol=0, atol=REL_TOL * scale, err_msg=name)


def test_weights_normalised_over_all_rollouts(sharded):
    """Gibbs weights ``softmax(-rho Jt)`` over all 16 rollouts, not within each device's 4."""
    log_w, integrand = sharded["log_w"].astype(np.float64), sharded["integrand"]
    weights = np.exp(log_w - logsumexp(log_w))
    blocks = log_w.reshape(N_DEVICES, -1)  # device d holds rollouts 4d .. 4d+3
    per_device = np.exp(blocks - logsumexp(blocks, axis=1, keepdims=True)).ravel() / N_DEVICES

    # Power of the check: per-device normalisation rescales device d's weights by
    # exp(LSE - LSE_d) / 4, which must be far from 1 for some device.
    block_mass = np.exp(logsumexp(blocks, axis=1) - logsumexp(log_w))
    assert np.max(np.abs(block_mass * N_DEVICES - 1)) > 0.1
    expected = {
        "stso_loss": np.sum(weights * integrand),
        "ess": 1 / np.sum(weights**2),
        "max_weight": np.max(weights),
    }
    wrong = {
        "stso_loss": np.sum(per_device * integrand),
        "ess": 1 / np.sum(per_device**2),
        "max_weight": np.max(per_device),
    }
    for name, value in expected.items():
        assert abs(wrong[name] - value) > 100 * REL_TOL * abs(value), name
        for estimator in stso.ESTIMATORS:
            for n in (1, N_DEVICES):
                got = float(sharded[f"metric_{estimator}_{n}_{name}"])
                assert got == pytest.approx(value, rel=REL_TOL), (estimator, n, name)


def test_same_seed_same_rollouts_on_one_two_four_devices(sharded):
    """Rollout r's noise comes from split(key, R)[r] whatever the layout, so each rollout's
    trajectory is the same. Each runs the same float32 ops in every layout (only the batch
    XLA vectorises over differs, a few ulps per step) and the implicit heat step is a
    contraction, so the states agree to ~ steps * 4 ulps ~ 2e-6 relative; 1e-5 is used."""
    states, controls = sharded["states_1"], sharded["controls_1"]
    scale = np.max(np.abs(states))
    # the rollouts differ from one another by far more than the tolerance, so a permutation
    # of rollouts across devices would be caught
    flat = states.reshape(N_ROLLOUTS, -1)
    gaps = np.abs(flat[:, None, :] - flat[None, :, :]).max(axis=-1)
    assert np.min(gaps[~np.eye(N_ROLLOUTS, dtype=bool)]) > 1e3 * 1e-5 * scale
    for n in (2, N_DEVICES):
        np.testing.assert_allclose(sharded[f"states_{n}"], states, rtol=0, atol=1e-5 * scale)
        np.testing.assert_allclose(
            sharded[f"controls_{n}"], controls, rtol=0, atol=1e-5 * np.max(np.abs(controls))
        )


def test_rollouts_not_dividing_over_devices_is_a_value_error_before_compiling(sharded):
    report = json.loads(str(sharded["not_divisible"]))
    assert report["message"] == (
        f"n_rollouts must be a multiple of the number of devices ({N_DEVICES}), got 6"
    )
    assert report["compile_events"] == []


@pytest.mark.parametrize("devices", [0, -1, "too many", True, 2.0, [], "repeated", "cpu"])
def test_bad_device_count_is_a_value_error(small_problem, devices):
    if devices == "too many":
        devices = len(jax.devices()) + 1
    elif devices == "repeated":
        devices = [jax.devices()[0]] * 2
    optimizer = stso.make_optimizer(small_problem.grid, stso.OptimizerConfig())
    with pytest.raises(ValueError, match="devices must"):
        stso.make_update(small_problem, optimizer, n_rollouts=4, devices=devices)


def test_more_devices_than_cores_are_jaxs_to_judge_once_its_backend_runs():
    """A process that started JAX with more CPU devices than cores (a notebook's own
    jax_num_cpu_devices): the core count no longer decides, the devices JAX has do."""
    jax.devices()  # the backend runs
    cores = available_cores()
    assert configure_devices(8, cores + 1) is None


@pytest.mark.slow
def test_cli_devices_not_dividing_rollouts_exits_2_with_one_line(tmp_path):
    """``stso train --devices 2 --rollouts 3``: status 2 and one line, before any training."""
    proc = subprocess.run(
        [sys.executable, "-m", "stso_jax.cli", "train", "heat1d", "--devices", "2"]
        + ["--rollouts", "3", "--iterations", "1", "--out", str(tmp_path / "run"), "--quiet"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert proc.returncode == 2, proc.stderr[-4000:]
    expected = "rollouts must be a multiple of the number of devices (2), got 3"
    if len(os.sched_getaffinity(0)) < 2:  # a one-core machine refuses the second device
        expected = "devices must be between 1 and the 1 CPU core(s), got 2 (a resumed run may "
        expected += "take another count: --devices N)"
    assert proc.stderr.splitlines() == [f"stso train: error: {expected}"]


if __name__ == "__main__":
    _worker(sys.argv[1])
