"""``stso compare``: runs side by side from their summaries, or on common noise with paired
standard errors."""

import dataclasses
import json
import pathlib

import numpy as np
import pytest

import stso_jax as stso
from stso_jax import cli
from stso_jax.training.compare import compare_runs, paired_ratio

TINY = ["n_points=8", "hidden=[8]", "n_actuators=2", "eval_rollouts=16"]


def _train(out, seed, *extra):
    argv = ["train", "heat1d", "--out", str(out), "--devices", "1", "--quiet"]
    argv += ["--iterations", "4", "--rollouts", "8", "--seed", str(seed), "--no-plot"]
    assert cli.main([*argv, "--set", *TINY, *extra]) == 0


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("compare")
    _train(root / "a", 3)
    _train(root / "b", 4)
    return root / "a", root / "b"


def test_the_paired_standard_error_is_the_spread_of_the_ratio_over_replications():
    # a and b share most of their noise (as two designs' costs on common noise do): the ratio
    # of their means varies far less than either mean, and the delta-method standard error
    # must match that variation (within the ~3 % Monte Carlo error of 2000 replications)
    rng = np.random.default_rng(0)
    replications, rollouts = 2000, 50
    common = rng.gamma(4.0, 1.0, size=(replications, rollouts))
    b = common + 0.1 * rng.normal(size=common.shape)
    a = 0.8 * common + 0.1 * rng.normal(size=common.shape)
    estimates = [paired_ratio(x, y) for x, y in zip(a, b)]
    ratios = np.array([r for r, _ in estimates])
    errors = np.array([se for _, se in estimates])
    assert abs(ratios.mean() - 0.8) < 3 * ratios.std() / np.sqrt(replications)
    assert np.median(errors) == pytest.approx(ratios.std(), rel=0.1)
    unpaired = np.sqrt(a.var(axis=1) / rollouts + 0.64 * b.var(axis=1) / rollouts) / b.mean(1)
    assert np.median(errors) < 0.2 * np.median(unpaired)
    assert paired_ratio(2.0 * b[0], b[0]) == (pytest.approx(2.0), pytest.approx(0.0, abs=1e-12))


def test_a_comparison_names_the_config_fields_its_runs_differ_in():
    from stso_jax.training.compare import config_differences
    from stso_jax.training.run_config import RunConfig

    codesign = RunConfig.default("heat1d")
    even = codesign.with_overrides({"placement": "even", "position_lr": 0.0, "seed": 5})
    assert config_differences([codesign, even]) == {
        "optimizer.position_lr": [0.01, 0.0],
        "placement": ["random", "even"],
    }  # the seed has a column of its own
    assert config_differences([codesign, codesign.with_overrides({"seed": 1})]) == {}
    # two problem files with the same fields, or one file edited between the runs
    lab, lin = (
        dataclasses.replace(codesign, problem=f"{name}.py:build", problem_source=f"/w/{name}.py")
        for name in ("lab", "lab_lin")
    )
    assert config_differences([lab, lin]) == {"problem": ["/w/lab.py", "/w/lab_lin.py"]}
    then, now = (dataclasses.replace(lab, fingerprint={"source_sha256": digest}) for digest in "ab")
    assert config_differences([then, now]) == {"problem_sha256": ["a", "b"]}
    # a run of a Problem object has no problem fields to set beside heat1d's (kappa, ...)
    python = dataclasses.replace(codesign, problem=None, problem_config=None)
    assert config_differences([codesign, python]) == {"problem": ["heat1d", "a Problem object"]}
    other_kappa = codesign.with_overrides({"kappa": 500.0})  # still told beside the object run
    assert config_differences([codesign, other_kappa, python]) == {
        "kappa": [1000.0, 500.0, None],
        "problem": ["heat1d", "heat1d", "a Problem object"],
    }


@pytest.mark.slow
def test_summaries_are_read_and_printed_without_evaluating(runs, capsys):
    a, b = runs
    assert cli.main(["compare", str(a), str(b)]) == 0
    out = capsys.readouterr().out
    comparison = compare_runs([a, b])
    assert comparison["mode"] == "summaries"
    assert comparison["config_differences"] == {} and "differ in" not in out
    for path, row in zip((a, b), comparison["runs"]):
        summary = json.loads((path / "summary.json").read_text())
        assert row["state_cost_ratio"] == summary["state_cost_ratio"]
        assert row["seed"] == summary["seed"] and str(path) in out
        assert f"{summary['state_cost_ratio']:.4f}" in out
        objective = summary["state_cost_controlled_mean"] + summary["control_effort_mean"] / 2
        assert row["objective_mean"] == pytest.approx(objective) and f"{objective:.4g}" in out


@pytest.mark.slow
def test_common_noise_evaluates_every_design_on_the_same_rollouts(runs, tmp_path, capsys):
    a, b = runs
    comparison = compare_runs([a, b], rollouts=16, eval_seed=2)
    first, second = comparison["runs"]
    assert first["relative_to_first"] == 0.0 and first["relative_to_first_se"] == 0.0
    # the same noise: the uncontrolled system, which no design touches, costs the same
    assert first["state_cost_uncontrolled_mean"] == second["state_cost_uncontrolled_mean"]
    # and each design's cost is its evaluation on evaluation stream 2 of seed 0
    costs, objectives = [], []
    for path in (a, b):
        run = stso.load_run(path)
        evaluation = stso.evaluate(run.problem, run.design, rollouts=16, seed=0, eval_seed=2)
        costs.append(np.asarray(evaluation.controlled.state_cost))
        objectives.append(costs[-1] + 0.5 * np.asarray(evaluation.controlled.control_effort))
    ratio, se = paired_ratio(costs[1], costs[0])
    assert second["relative_to_first"] == pytest.approx(ratio - 1.0, rel=1e-6)
    assert second["relative_to_first_se"] == pytest.approx(se, rel=1e-6)
    # the objective training minimises, J + P/2, paired the same way
    assert second["objective_mean"] == pytest.approx(np.mean(objectives[1]), rel=1e-6)
    ratio_objective, se_objective = paired_ratio(objectives[1], objectives[0])
    assert second["objective_relative_to_first"] == pytest.approx(ratio_objective - 1, rel=1e-6)
    assert second["objective_relative_to_first_se"] == pytest.approx(se_objective, rel=1e-6)
    assert ratio_objective != pytest.approx(ratio, rel=1e-3)  # not the state cost's again

    out_json, out_png = tmp_path / "c.json", tmp_path / "c.png"
    argv = ["compare", str(a), str(b), "--rollouts", "16", "--seed", "2", "--quiet"]
    assert cli.main([*argv, "--json", str(out_json), "--plot", str(out_png)]) == 0
    printed = capsys.readouterr().out
    assert "common noise" in printed and "+0.00 % ± 0.00" in printed
    assert json.loads(out_json.read_text())["runs"][1]["relative_to_first"] == pytest.approx(
        ratio - 1.0, rel=1e-6
    )
    assert out_png.read_bytes()[:4] == b"\x89PNG"
    assert cli.main([*argv, "--json", str(out_json)]) == 2  # never replaced silently
    assert "exists; pass --overwrite" in capsys.readouterr().err
    # "-": the JSON alone on stdout; a link or a device is never renamed over
    assert cli.main([*argv, "--json", "-"]) == 0
    assert json.loads(capsys.readouterr().out)["runs"][1]["relative_to_first"] == pytest.approx(
        ratio - 1.0, rel=1e-6
    )
    link = tmp_path / "link.json"
    link.symlink_to(out_json)
    for target in (str(link), "/dev/null"):
        assert cli.main([*argv, "--json", target, "--overwrite"]) == 2
        assert "--json must name a regular file" in capsys.readouterr().err
    assert link.is_symlink() and pathlib.Path("/dev/null").exists()


@pytest.mark.slow
def test_runs_of_different_systems_are_not_compared_on_common_noise(runs, tmp_path, capsys):
    a, _ = runs
    other = tmp_path / "other"
    _train(other, 3, "rho=2.0")
    assert cli.main(["compare", str(a), str(other)]) == 0  # summaries: any runs
    capsys.readouterr()
    assert cli.main(["compare", str(a), str(other), "--rollouts", "8"]) == 2
    assert "simulate different systems (rho: 1.0 and 2.0)" in capsys.readouterr().err
    # the same system, another cost: caught by the uncontrolled cost on the same noise
    weighted = tmp_path / "weighted"
    _train(weighted, 3, "kappa=500.0")
    assert cli.main(["compare", str(a), str(weighted), "--rollouts", "8", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "score the uncontrolled system differently" in err
    assert "their problems differ in kappa: 1000.0 and 500.0)" in err  # why, and only that


def test_bad_comparisons_are_one_line_errors(tmp_path, capsys):
    assert cli.main(["compare", str(tmp_path)]) == 2
    assert "two or more run directories" in capsys.readouterr().err
    assert cli.main(["compare", str(tmp_path), str(tmp_path / "x")]) == 2
    assert "is not a run directory" in capsys.readouterr().err
    assert cli.main(["compare", str(tmp_path / "x"), str(tmp_path)]) == 2
    assert f"{tmp_path / 'x'} does not exist" in capsys.readouterr().err
    plot = str(tmp_path / "no" / "cmp.png")
    assert cli.main(["compare", str(tmp_path), str(tmp_path), "--plot", plot]) == 2
    assert f"--plot: the directory of {plot} does not exist" in capsys.readouterr().err
    with pytest.raises(ValueError, match="paths must be a list of run directories"):
        stso.compare_runs(str(tmp_path))
    assert cli.main(["compare", "a", "b", "--rollouts", "1"]) == 2
    assert "rollouts must be an integer >= 2" in capsys.readouterr().err
    assert cli.main(["compare", "a", "b", "--seed", "-1"]) == 2
    assert "stso compare: error: seed must be" in capsys.readouterr().err  # the flag's name
    # compare writes nothing into a run, not even its own output (a run's config.json was
    # replaced by the table with --overwrite)
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}")
    (run / "checkpoints").mkdir()
    (run / "figures").mkdir()
    for name in ("config.json", "eval-seed0.json", "checkpoints/x.json", "figures/figures.json"):
        out = str(run / name)
        argv = ["compare", str(tmp_path / "x"), str(run), "--json", out, "--overwrite"]
        assert cli.main(argv) == 2
        assert f"--json {out} is a file of the compared run {run}" in capsys.readouterr().err
    assert (run / "config.json").read_text() == "{}"
    # a file of one's own inside a run directory is not the run's
    argv = ["compare", str(tmp_path / "x"), str(run), "--json", str(run / "vs_other.json")]
    assert cli.main(argv) == 2
    assert "is a file of the compared run" not in capsys.readouterr().err
