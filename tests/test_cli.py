"""The ``stso`` command's contract: commands, files, CSV columns, JSON keys, exit statuses."""

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

import stso_jax as stso
from stso_jax import cli, keys, problems
from stso_jax.config import DEFAULT_ESTIMATOR
from stso_jax.evaluation import Evaluation, evaluate
from stso_jax.problems import registry
from stso_jax.training.devices import available_cores
from stso_jax.training.run import load_run
from stso_jax.training.run_dir import RunDirectory

# A heat1d that compiles in about a second (8 nodes, 5 steps); one device, as in the rest of
# the test process.
TINY = [
    "n_points=8",
    "dt=0.1",
    "horizon=0.5",
    "hidden=[8]",
    "n_actuators=2",
    "eval_rollouts=16",
    "checkpoint_every=2",
    "policy_lr=0.01",
]


def tiny_with(*items):
    """TINY with ``items`` (``FIELD=VALUE``) in place of its own of those fields (``--set`` of
    one field twice is refused)."""
    fields = {item.split("=")[0] for item in items}
    return [t for t in TINY if t.split("=")[0] not in fields] + list(items)


REQUIRED_COLUMNS = [
    "iteration",
    "loss",
    "state_cost_mean",
    "state_cost_std",
    "control_effort",
    "ess",
    "seconds",
]
REQUIRED_SUMMARY = [
    "state_cost_controlled_mean",
    "state_cost_controlled_std",
    "state_cost_uncontrolled_mean",
    "state_cost_uncontrolled_std",
    "control_effort_mean",
    "objective_controlled_mean",
    "control_effort_per_actuator",
    "actuator_positions",
    "iterations",
    "estimator",
]
FIGURES = ["spacetime.png", "final_snapshot.png", "convergence.png", "actuators.png"]


def train_args(out, *extra):
    return ["train", "heat1d", "--out", str(out), "--devices", "1", "--quiet", *extra]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "heat1d"
    argv = train_args(out, "--iterations", "4", "--rollouts", "8", "--seed", "3", "--set", *TINY)
    assert cli.main(argv) == 0
    return out


@pytest.fixture
def run_copy(run_dir, tmp_path):
    return Path(shutil.copytree(run_dir, tmp_path / "copy"))


def test_list_prints_every_problem_with_its_description(capsys):
    assert cli.main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(problems.names())
    for name, line in zip(problems.names(), lines):
        assert line.split()[0] == name
        assert problems.get(name).description in line


@pytest.mark.slow
def test_train_writes_the_run_directory(run_dir):
    config = json.loads((run_dir / "config.json").read_text())
    assert config["problem"] == "heat1d"
    assert config["problem_config"]["n_points"] == 8 and config["problem_config"]["hidden"] == [8]
    assert config["train_config"]["iterations"] == 4 and config["train_config"]["seed"] == 3

    metrics = RunDirectory(run_dir).read_metrics()
    header = (run_dir / "metrics.csv").read_text().splitlines()[0].split(",")
    assert header[: len(REQUIRED_COLUMNS)] == REQUIRED_COLUMNS
    for column in ("stso_loss", "max_weight", "grad_norm", "position_0", "position_1", "width_0"):
        assert column in header
    assert metrics["iteration"] == [0.0, 1.0, 2.0, 3.0]
    assert all(np.isfinite(metrics["loss"])) and np.all(np.diff(metrics["seconds"]) > 0)

    summary = json.loads((run_dir / "summary.json").read_text())
    for key in REQUIRED_SUMMARY:
        assert key in summary, key
    assert summary["iterations"] == 4 and summary["estimator"] == DEFAULT_ESTIMATOR
    assert summary["eval_rollouts"] == 16 and len(summary["control_effort_per_actuator"]) == 2
    assert np.shape(summary["actuator_positions"]) == (2, 1)
    # the checkpoints hold steps 2 and 4 (every 2 iterations), the latest being the final one
    steps = sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())
    assert steps == [2, 4] and summary["checkpoint_latest"] == 4
    for name in FIGURES:
        assert (run_dir / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the figures the run wrote are listed: what --force deletes there
    listed = json.loads((run_dir / "figures" / "figures.json").read_text())["figures"]
    assert set(listed) == {p.name for p in (run_dir / "figures").glob("*.png")} >= set(FIGURES)


@pytest.mark.slow
def test_config_json_reproduces_the_run(run_dir, tmp_path):
    again = tmp_path / "again"
    argv = ["train", "--config", str(run_dir / "config.json"), "--out", str(again), "--quiet"]
    assert cli.main([*argv, "--no-eval"]) == 0
    a, b = RunDirectory(run_dir).read_metrics(), RunDirectory(again).read_metrics()
    assert set(a) == set(b)
    for column in a:
        if column != "seconds":
            assert a[column] == b[column], column
    state_a, state_b = load_run(run_dir).state, load_run(again).state
    for x, y in zip(jax.tree.leaves(state_a), jax.tree.leaves(state_b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_an_existing_run_is_never_overwritten(run_dir, capsys):
    before = (run_dir / "metrics.csv").read_bytes()
    assert cli.main(train_args(run_dir, "--iterations", "2", "--set", *TINY)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "already holds a run" in err[0] and "--resume" in err[0]
    assert (run_dir / "metrics.csv").read_bytes() == before


def test_force_deletes_only_the_run_files(tmp_path):
    run = RunDirectory(tmp_path / "run")
    run.path.mkdir()
    for name in ("metrics.csv", "summary.json", "eval-seed2.json", "notes.txt"):
        (run.path / name).write_text("x")
    run.config.write_text('{"train_config": {}}')  # a run's (what --force may replace)
    (run.path / "checkpoints" / "3").mkdir(parents=True)
    (run.path / "checkpoints" / "4.orbax-checkpoint-tmp-1").mkdir()
    with run.open("force"):
        pass
    assert sorted(p.name for p in run.path.iterdir()) == [".lock", "notes.txt"]
    # your files in checkpoints/ stay (the whole folder went), and so does it
    (run.path / "checkpoints" / "3").mkdir(parents=True)
    (run.path / "checkpoints" / "notes.txt").write_text("x")
    (run.path / "checkpoints" / "2024.txt").write_text("x")
    (run.path / "checkpoints" / "3.damaged2").mkdir()  # set aside by a reader: the run's
    (run.path / "checkpoints" / "mine").mkdir()
    run.config.write_text('{"train_config": {}}')
    with run.open("force"):
        pass
    kept = sorted(p.name for p in (run.path / "checkpoints").iterdir())
    assert kept == ["2024.txt", "mine", "notes.txt"]


def test_force_leaves_a_config_json_that_no_run_wrote(tmp_path, capsys):
    """A directory whose config.json is someone else's is not overwritten by --force: it
    deleted that config.json and the other files of the run names there."""
    other = tmp_path / "other"
    other.mkdir()
    (other / "config.json").write_text('{"my": "settings"}')
    (other / "metrics.csv").write_text("mine")
    argv = ["train", "heat1d", "--out", str(other), "--force", "--iterations", "1"]
    assert cli.main(argv) == 2
    assert "is not a stso run's (it has no train_config)" in capsys.readouterr().err
    assert sorted(p.name for p in other.iterdir() if p.name != ".lock") == [
        "config.json",
        "metrics.csv",
    ]
    assert (other / "config.json").read_text() == '{"my": "settings"}'
    (other / "config.json").write_text('["not", "a", "run"]')
    assert cli.main(argv) == 2
    assert "is not a stso run's (it has no train_config)" in capsys.readouterr().err
    # a config.json that is not JSON, or none, beside files of a run's names: yours too (a run
    # writes its config.json whole, first); a new run is refused without offering --force
    for config in ("my notes", None):
        if config is None:
            (other / "config.json").unlink()
        else:
            (other / "config.json").write_text(config)
        for flags in (["--force"], []):
            assert cli.main([a for a in argv if a != "--force"] + flags) == 2
            err = capsys.readouterr().err
            why = "it is missing" if config is None else "it is not JSON"
            assert f"is not a stso run's ({why}): the files named as a run's here" in err
            assert "--force would delete them" in err and "metrics.csv)" in err
        assert (other / "metrics.csv").read_text() == "mine"
    # a folder of yours named as a run's file stays (--force deleted it whole)
    (other / "summary.json").mkdir()
    (other / "summary.json" / "mine.txt").write_text("x")
    RunDirectory(other).delete_run_files()
    assert (other / "summary.json" / "mine.txt").read_text() == "x"


@pytest.mark.parametrize(
    "args, field",
    [
        (["--set", "kappa=-1"], "kappa"),
        (["--set", "n_points=abc"], "n_points"),
        (["--set", "regions=[[0.3, 0.2, 1.0]]"], "regions"),
        (["--set", "bogus=1"], "bogus"),
        (["--iterations", "0"], "iterations"),
        (["--rollouts", "7.5"], "rollouts"),
        (["--estimator", "newton"], "estimator"),
        (["--snap", "nearest"], "snap"),
        (["--seed", "-1"], "seed"),
        (["--set", "eval_every=-2"], "eval_every"),
        (["--set", "lr_recovery=0.5"], "lr_recovery must be a number >= 1"),
        (["--set", "dt=0.03"], "horizon must be a whole number (>= 1) of steps dt=0.03"),
        (["--rollouts", "3", "--devices", "2"], "multiple of the number of devices (2), got 3"),
        # a flag and --set of one field: --set would win wherever each stands
        (["--iterations", "2", "--set", "iterations=3"], "iterations is given twice"),
        (["--set", "train.seed=3", "--seed", "2"], "seed is given twice"),
        (["--snap", "round", "--set", "optimizer.snap=none"], "optimizer.snap is given twice"),
        # two --set of one field, whatever its spelling: the later would win silently
        (["--set", "n_points=16", "--set", "n_points=32"], "n_points is given twice"),
        (["--set", "problem.n_points=16", "n_points=32"], "n_points is given twice"),
        (["--set", "policy_lr=0.1", "--set", "optimizer.policy_lr=0.2"], "policy_lr is given"),
        # an assignment after another flag is no longer --set's
        (["--set", "kappa=1", "--rollouts", "4", "eval_rollouts=4"], "--set again after it"),
        # no abbreviated flags: a prefix would change meaning when a flag is added
        (["--iteration", "3"], "unrecognized arguments: --iteration 3"),
        (["--overwrite"], "replaces a run's directory with --force"),
    ],
)
def test_bad_values_exit_2_with_one_line(tmp_path, capsys, args, field):
    out = tmp_path / "run"
    assert cli.main(train_args(out, *args)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert field in err[0] and "Traceback" not in err[0]
    assert not out.exists()


def test_an_out_that_is_a_file_or_empty_and_a_bad_checkpoint_are_refused_before_the_engine(
    tmp_path, capsys, monkeypatch
):
    """Said before the engine (JAX, the problem's build, compilation) starts: they took 15-23 s
    for --out, and --out '' trained into runs/heat1d."""

    def engine(name):
        raise AssertionError(f"the engine was imported ({name})")

    monkeypatch.setattr(cli, "_engine", engine)
    (tmp_path / "afile").write_text("mine")
    assert cli.main(["train", "heat1d", "--out", str(tmp_path / "afile")]) == 2
    assert "is a file" in capsys.readouterr().err
    assert (tmp_path / "afile").read_text() == "mine"
    assert cli.main(["train", "heat1d", "--out", ""]) == 2
    assert "--out must name a directory, got ''" in capsys.readouterr().err
    for bad in ("foo", "BEST", "", "²", "-1"):
        assert cli.main(["eval", str(tmp_path), "--checkpoint", bad]) == 2
        assert "--checkpoint must be latest, best or a step" in capsys.readouterr().err


def test_running_out_of_memory_is_one_line(tmp_path, capsys, monkeypatch):
    """A MemoryError (NumPy) or XLA's RESOURCE_EXHAUSTED is the sizes asked for, not a bug of
    the library: exit 70 with one line, no traceback."""
    for error in (MemoryError(), RuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating")):

        def engine(name, error=error):
            raise error

        monkeypatch.setattr(cli, "_engine", engine)
        assert cli.main(train_args(tmp_path / "run")) == 70
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "out of memory" in err[0] and "Traceback" not in err[0], err


def test_unknown_problem_and_bad_resume_exit_2(run_dir, tmp_path, capsys):
    assert cli.main(["train", "no_such_problem", "--out", str(tmp_path / "x")]) == 2
    assert "problem must be one of" in capsys.readouterr().err
    assert cli.main(["train", "--resume", str(run_dir), "--iterations", "2"]) == 2
    assert "iterations must be >= 4 to resume this run" in capsys.readouterr().err
    assert json.loads((run_dir / "config.json").read_text())["train_config"]["iterations"] == 4
    assert cli.main(["train", "--resume", str(run_dir), "--set", "kappa=5"]) == 2
    assert "kappa cannot change when resuming" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert cli.main(["train", "--resume", str(tmp_path / "empty")]) == 2
    assert "config.json does not exist" in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"checkpoint must be latest, best or one of \[2, 4\]"):
        load_run(run_dir, checkpoint="first")


def test_compare_of_a_run_with_no_design_says_there_is_nothing_to_compare(
    run_dir, run_copy, capsys
):
    shutil.rmtree(run_copy / "checkpoints")
    (run_copy / "summary.json").write_text(json.dumps({"status": "non_finite"}))
    assert cli.main(["compare", str(run_dir), str(run_copy)]) == 2
    err = capsys.readouterr().err
    assert "no held-out evaluation and no checkpoint" in err and "stso plot" not in err


def test_compare_names_the_runs_that_did_not_complete(run_dir, run_copy, capsys):
    summary = json.loads((run_copy / "summary.json").read_text())
    (run_copy / "summary.json").write_text(json.dumps({**summary, "status": "interrupted"}))
    assert cli.main(["compare", str(run_dir), str(run_copy)]) == 0
    assert f"not completed: {run_copy} (interrupted)" in capsys.readouterr().out


def test_status_says_which_runs_are_done_and_which_are_in_use(run_dir, run_copy, capsys):
    assert cli.main(["status", str(run_dir)]) == 0
    line = capsys.readouterr().out.strip()
    ratio = json.loads((run_dir / "summary.json").read_text())["state_cost_ratio"]
    assert line == f"{run_dir}: done: 4 iterations, held-out state cost ratio {ratio:.4g}"
    summary = json.loads((run_copy / "summary.json").read_text())
    (run_copy / "summary.json").write_text(json.dumps({**summary, "state_cost_ratio": 3.5}))
    assert cli.main(["status", str(run_copy)]) == 0
    assert "ratio 3.5 (no better than no control)" in capsys.readouterr().out
    with RunDirectory(run_copy).open("update"):  # as stso eval holds it
        assert cli.main(["status", str(run_copy), str(run_dir / "figures"), "--json"]) == 2
    out, err = capsys.readouterr()
    (copy,) = json.loads(out)  # the run that is one is still reported
    assert copy["in_use_by"] is not None and str(os.getpid()) in copy["in_use_by"]
    assert not copy["done"] and copy["resume"] is None
    assert (copy["iterations"], copy["planned"], copy["status"]) == (4, 4, "completed")
    assert (
        err.strip() == f"stso status: error: {run_dir / 'figures'} is not a run directory "
        "(no config.json)"
    )
    (run_copy / "figures" / "actuators.png").unlink()  # done, but not all its figures
    assert cli.main(["status", str(run_copy)]) == 0
    assert (
        capsys.readouterr()
        .out.strip()
        .endswith(f"figures not drawn of this design; go on with: stso plot {run_copy}")
    )


def test_status_of_damaged_moved_or_oddly_named_runs_says_what_goes_on(run_dir, tmp_path, capsys):
    def status(path):
        assert cli.main(["status", "--json", str(path)]) == 0
        (one,) = json.loads(capsys.readouterr().out)
        return one

    cut = Path(shutil.copytree(run_dir, tmp_path / "cut run"))  # a space in its name
    text = (cut / "summary.json").read_text()
    (cut / "summary.json").write_text(text[:100])  # cut by a crash: still a run
    one = status(cut)
    assert one["status"] is None and "cannot be read as JSON" in one["message"]
    assert one["resume"] == f"stso train --resume '{cut}'"  # quoted for a shell
    edited = Path(shutil.copytree(run_dir, tmp_path / "edited"))
    summary = json.loads(text)
    (edited / "summary.json").write_text(json.dumps({**summary, "state_cost_ratio": "0.8"}))
    assert cli.main(["status", str(edited)]) == 0  # a line, not a traceback
    assert capsys.readouterr().out.strip().endswith("done: 4 iterations, no ratio")
    # stopped after its last iteration (in the evaluation): what finishes it is stso plot
    (edited / "summary.json").write_text(json.dumps({**summary, "status": "interrupted"}))
    assert status(edited)["resume"] == f"stso plot {edited}"
    # a problem file that moved: no command can go on until it is back
    config = json.loads((edited / "config.json").read_text())
    config["problem_source"] = f"{tmp_path / 'gone' / 'lab.py'}:build"
    (edited / "config.json").write_text(json.dumps(config))
    one = status(edited)
    assert one["resume"] is None and one["missing_problem_file"] == str(tmp_path / "gone/lab.py")


@pytest.mark.slow
def test_status_of_a_resume_stopped_on_the_way_names_the_checkpoint_and_the_command(
    run_copy, capsys
):
    def stop(iteration, row, state):
        raise KeyboardInterrupt

    stso.train(out=run_copy, resume=True, iterations=7, progress=False, callback=stop)
    assert cli.main(["status", str(run_copy), "--json"]) == 0
    (status,) = json.loads(capsys.readouterr().out)
    assert (status["status"], status["iterations"], status["planned"]) == ("interrupted", 5, 7)
    assert not status["done"] and status["resume"] == f"stso train --resume {run_copy}"
    assert cli.main(["status", str(run_copy)]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith(f"{run_copy}: interrupted: checkpoint 5 of 7 iterations; ")
    assert line.endswith(f"; go on with: stso train --resume {run_copy}")


@pytest.mark.slow
def test_resuming_a_done_run_keeps_its_evaluation_and_figures(run_copy, capsys):
    """A retrying wrapper resumes runs that are done: nothing is evaluated or drawn again."""
    kept = [run_copy / "evaluation.npz", *(run_copy / "figures").glob("*.png")]
    written = {path: path.stat().st_mtime_ns for path in kept}
    summary = json.loads((run_copy / "summary.json").read_text())
    assert cli.main(["train", "--resume", str(run_copy), "--quiet"]) == 0
    assert "completed 4 iterations (trained, evaluated and drawn already: nothing to do)" in (
        capsys.readouterr().out
    )
    assert {path: path.stat().st_mtime_ns for path in kept} == written
    again = json.loads((run_copy / "summary.json").read_text())
    assert again["status"] == "completed"
    assert again["state_cost_ratio"] == summary["state_cost_ratio"]
    (run_copy / "figures" / "actuators.png").unlink()  # a figure missing: all drawn again
    assert cli.main(["train", "--resume", str(run_copy), "--quiet"]) == 0
    assert "nothing to do" not in capsys.readouterr().out
    assert (run_copy / "figures" / "actuators.png").is_file()
    # trained on without figures: the figures there are of the earlier design, drawn again
    argv = ["train", "--resume", str(run_copy), "--quiet", "--iterations", "5", "--no-plot"]
    assert cli.main(argv) == 0
    before = (run_copy / "figures" / "actuators.png").stat().st_mtime_ns
    assert cli.main(["train", "--resume", str(run_copy), "--quiet"]) == 0
    assert "nothing to do" not in capsys.readouterr().out
    assert (run_copy / "figures" / "actuators.png").stat().st_mtime_ns > before
    assert json.loads((run_copy / "figures" / "figures.json").read_text())["iteration"] == 5


@pytest.mark.slow
def test_a_hand_edited_config_json_is_refused_naming_the_field(run_copy, capsys):
    """config.json keeps what the run started with: editing kappa or the seed by hand would
    make the resumed run another one that config.json then misdescribes."""
    path = run_copy / "config.json"
    original = path.read_text()
    for section, field, value in (("problem_config", "kappa", 5.0), ("train_config", "seed", 7)):
        data = json.loads(original)
        before = data[section][field]
        data[section][field] = value
        path.write_text(json.dumps(data))
        assert cli.main(["train", "--resume", str(run_copy), "--iterations", "5"]) == 2
        err = capsys.readouterr().err
        assert f"config.json was edited since the run started ({field}: {before!r} then" in err
        assert cli.main(["eval", str(run_copy), "--rollouts", "4"]) == 2
        assert "cannot evaluate this run: config.json was edited" in capsys.readouterr().err
        both = [str(run_copy), str(run_copy)]
        assert cli.main(["compare", *both, "--rollouts", "4", "--quiet"]) == 2
        assert "cannot compare this run: config.json was edited" in capsys.readouterr().err
    with pytest.warns(UserWarning, match="loaded with the edited config"):
        load_run(run_copy)
    # a nested config is compared field by field; one a newer version added is left out
    data = json.loads(original)
    data["train_config"]["optimizer"]["b1"] = 0.5
    path.write_text(json.dumps(data))
    assert cli.main(["eval", str(run_copy), "--rollouts", "4"]) == 2
    assert "(optimizer.b1: 0.9 then, 0.5 now)" in capsys.readouterr().err
    data = json.loads(original)  # a dict-valued field gains an entry: compared whole
    data["train_config"]["optimizer"]["learning_rates"] = {"gain": 0.1}
    path.write_text(json.dumps(data))
    assert cli.main(["eval", str(run_copy), "--rollouts", "4"]) == 2
    assert "(optimizer.learning_rates: {} then, {'gain': 0.1} now)" in capsys.readouterr().err
    # a search and replace that changes both copies of a field: the record's digest is off
    data = json.loads(original)
    data["problem_config"]["kappa"] = data["fingerprint"]["trained_with"]["problem_config"][
        "kappa"
    ] = 5.0
    path.write_text(json.dumps(data))
    assert cli.main(["eval", str(run_copy), "--rollouts", "4"]) == 2
    assert "no longer matches its SHA-256" in capsys.readouterr().err
    assert cli.main(["train", "--resume", str(run_copy), "--iterations", "5"]) == 2
    assert "cannot resume this run: config.json was edited" in capsys.readouterr().err
    # a writer that spells a whole float as an integer (1.0 as 1) changes no value
    data = json.loads(original)
    for section in (data["problem_config"], data["fingerprint"]["trained_with"]["problem_config"]):
        section["kappa"] = int(section["kappa"])
    path.write_text(json.dumps(data))
    assert cli.main(["eval", str(run_copy), "--rollouts", "4", "--seed", "2", "--quiet"]) == 0
    data = json.loads(original)
    del data["fingerprint"]["trained_with"]["train_config"]["optimizer"]["b2"]
    del data["fingerprint"]["trained_with"]["sha256"]
    del data["train_config"]["optimizer"]["b2"]  # as written before b2 (and the digest) existed
    path.write_text(json.dumps(data))
    with pytest.warns(UserWarning, match="b2"):  # the default it takes, not a refusal
        load_run(run_copy)
    data = json.loads(original)
    del data["fingerprint"]["noise_shape"]  # a run stored before it was recorded
    data["fingerprint"]["entry_of_a_later_version"] = 1
    data["fingerprint"]["grid"]["a_later_grid_entry"] = 1
    path.write_text(json.dumps(data))
    assert cli.main(["eval", str(run_copy), "--rollouts", "4", "--seed", "1", "--quiet"]) == 0
    data = json.loads(original)
    data["train_config"]["iterations"] = 6  # what a resume may change anyway
    path.write_text(json.dumps(data))
    assert cli.main(["eval", str(run_copy), "--rollouts", "4", "--quiet"]) == 0


@pytest.mark.slow
def test_a_resume_may_take_another_device_count_and_says_what_that_changes(run_copy, capsys):
    """A run trained on more cores than this machine has continues here with --devices N
    (the same noise; the rounding of the sums over another split of the rollouts)."""
    summary = json.loads((run_copy / "summary.json").read_text())
    summary["devices"] = 3  # as if its last session ran on a 3-core machine
    (run_copy / "summary.json").write_text(json.dumps(summary))
    argv = ["train", "--resume", str(run_copy), "--devices", "1", "--iterations", "5"]
    assert cli.main([*argv, "--no-eval", "--no-plot", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "split its rollouts over 3 device(s), this one over 1" in err
    assert json.loads((run_copy / "config.json").read_text())["train_config"]["devices"] == 1


@pytest.mark.slow
def test_eval_uses_fresh_noise_from_its_own_stream_and_keeps_the_training_results(run_copy, capsys):
    before = {name: (run_copy / name).read_bytes() for name in ("summary.json", "evaluation.npz")}
    assert cli.main(["eval", str(run_copy), "--rollouts", "32", "--seed", "1", "--quiet"]) == 0
    assert "ratio" in capsys.readouterr().out
    summary = json.loads((run_copy / "eval-seed1-r32.json").read_text())
    assert summary["eval_rollouts"] == 32 and summary["eval_seed"] == 1
    assert summary["checkpoint"] == 4
    # the arrays say which design they are of, as evaluation.npz does
    assert Evaluation.load(run_copy / "eval-seed1-r32.npz").iteration == summary["iterations"]
    for name, data in before.items():
        assert (run_copy / name).read_bytes() == data, name
    run = load_run(run_copy)
    seed = run.config.train.seed
    mine = evaluate(run.problem, run.design, rollouts=32, seed=seed, eval_seed=1).summary()
    np.testing.assert_allclose(
        summary["state_cost_controlled_mean"], mine["state_cost_controlled_mean"], rtol=1e-6
    )
    # ... and not the noise of any training iteration
    for i in range(4):
        key = keys.train_key(seed, i)
        other = evaluate(run.problem, run.design, key=key, rollouts=32).summary()
        assert other["state_cost_uncontrolled_mean"] != summary["state_cost_uncontrolled_mean"]
    # a second evaluation with the same settings is refused, unless told to overwrite; the
    # refusal says when the file is of an earlier checkpoint (a run resumed since)
    assert cli.main(["eval", str(run_copy), "--rollouts", "32", "--seed", "1", "--quiet"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    path = run_copy / "eval-seed1-r32.json"
    step = json.loads(path.read_text())["checkpoint"]
    path.write_text(json.dumps({**json.loads(path.read_text()), "checkpoint": step - 1}))
    assert cli.main(["eval", str(run_copy), "--rollouts", "32", "--seed", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"(of checkpoint {step - 1}; this evaluation would be of checkpoint {step})" in err
    argv = ["eval", str(run_copy), "--rollouts", "32", "--seed", "1", "--quiet", "--overwrite"]
    assert cli.main(argv) == 0


def test_plot_draws_the_figures_and_calls_the_problem_hook(run_copy, monkeypatch, capsys):
    calls = []

    def hook(problem, evaluation, figures):
        calls.append((problem.name, evaluation.n_rollouts, figures))
        path = figures / "extra.png"
        path.write_bytes(b"x")
        return [path]

    entry = registry.get("heat1d")
    monkeypatch.setitem(registry._REGISTRY, "heat1d", dataclasses.replace(entry, plot=hook))
    shutil.rmtree(run_copy / "figures")
    assert cli.main(["plot", str(run_copy)]) == 0
    printed = capsys.readouterr().out.split()
    assert [Path(p).name for p in printed] == [*FIGURES, "extra.png"]
    assert calls == [("heat1d", 16, run_copy / "figures")]


def _stso():
    script = Path(sys.executable).with_name("stso")
    return [str(script)] if script.exists() else [sys.executable, "-m", "stso_jax.cli"]


def test_the_installed_command_exits_2_without_a_traceback(tmp_path):
    done = subprocess.run(
        [*_stso(), "train", "heat1d", "--out", str(tmp_path / "r"), "--set", "kappa=-1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2
    assert done.stderr.strip() == ("stso train: error: kappa must be a finite number > 0, got -1.0")


# Runs a command with SIGINT at its default. A child inherits an *ignored* SIGINT (bash ignores
# it for `cmd &` without job control, so CI launched that way passes it on) and Python then
# installs no KeyboardInterrupt handler: the run would never see the test's Ctrl-C.
DEFAULT_SIGINT = [
    sys.executable,
    "-c",
    "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
    "os.execv(sys.argv[1], sys.argv[1:])",
]


def test_a_signal_while_the_engine_loads_stops_the_command_once_it_is_loaded(
    tmp_path, monkeypatch, capsys
):
    """Raised inside the import, the KeyboardInterrupt could land in one of JAX's garbage-
    collection callbacks, which swallow it (the run then went on as if no SIGTERM had come):
    it is held back until the import is done, then stops the command with exit 130."""
    finished, real = [], cli.importlib.import_module

    def loading(name, *args):
        if name != "stso_jax.training.run":  # the registry's imports, before the engine's
            return real(name, *args)
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(1000):  # Python runs the handler at the first chance: here
            time.sleep(0)
        finished.append(name)

    monkeypatch.setattr(cli.importlib, "import_module", loading)
    out = tmp_path / "run"
    assert cli.main(train_args(out, "--iterations", "2")) == 130
    assert finished == ["stso_jax.training.run"]  # nothing was raised inside the import
    assert capsys.readouterr().err.strip() == (
        "stso train: interrupted while starting; nothing was written"
    )
    assert not out.exists()
    # the same while the problem (a file of one's own, JAX with it) is imported, before that
    monkeypatch.undo()
    from stso_jax.training.run_config import RunConfig

    default = RunConfig.default.__func__

    def importing(cls, problem):
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(1000):
            time.sleep(0)
        finished.append(problem)
        return default(cls, problem)

    monkeypatch.setattr(RunConfig, "default", classmethod(importing))
    assert cli.main(train_args(out, "--iterations", "2")) == 130
    assert finished[-1] == "heat1d"  # held back: nothing was raised inside the import
    assert capsys.readouterr().err.strip() == (
        "stso train: interrupted while starting; nothing was written"
    )


@pytest.mark.slow
def test_ctrl_c_saves_a_checkpoint_and_resume_continues(tmp_path, capsys):
    out = tmp_path / "run"
    argv = [*_stso(), *train_args(out, "--iterations", "100000", "--rollouts", "8")]
    process = subprocess.Popen(
        [*DEFAULT_SIGINT, *argv, "--set", *tiny_with("checkpoint_every=100000")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # on a hang, SIGABRT below makes the child print every thread's Python stack
        env={**os.environ, "PYTHONFAULTHANDLER": "1"},
    )
    metrics = out / "metrics.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        if metrics.exists() and len(metrics.read_text().splitlines()) > 3:
            break
        time.sleep(0.2)
    process.send_signal(signal.SIGINT)
    try:
        stdout, stderr = process.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        process.send_signal(signal.SIGABRT)
        stdout, stderr = process.communicate(timeout=30)
        pytest.fail(f"stso train still ran 60 s after SIGINT; its stacks:\n{stderr}\n{stdout}")
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr
    done = len(RunDirectory(out).read_metrics()["iteration"])
    assert f"interrupted (SIGINT) after {done} iterations" in stdout
    assert done >= 3 and (out / "checkpoints" / str(done)).is_dir()
    resume = ["train", "--resume", str(out), "--iterations", str(done + 2), "--no-eval"]
    assert cli.main(resume) == 0
    assert (
        f"heat1d: resuming from checkpoint {done} of {done + 2} iterations"
        in capsys.readouterr().err
    )
    assert RunDirectory(out).read_metrics()["iteration"] == list(range(done + 2))


@pytest.mark.slow
def test_eval_reports_the_gaps_to_the_lq_optima(run_copy, capsys):
    argv = ["eval", str(run_copy), "--rollouts", "32", "--baseline", "lqr", "--quiet"]
    assert cli.main(argv) == 0
    out, err = capsys.readouterr()
    assert "policy gap" in out and "design gap" in out
    assert "LQ optima" not in err  # --quiet: no progress lines
    gaps = json.loads((run_copy / "eval-seed0-r32.json").read_text())["lqr"]
    # the best layout on nodes found is printed beside its nodes, in order, with its gap
    nodes = sorted(gaps["lq_codesign_node_position"])
    where = ", ".join(f"{p[0]:.3f}" for p in nodes)
    node_gap = cli._percent(gaps["design_gap_nodes_paired"], gaps["design_gap_nodes_paired_se"])
    assert (
        f"{gaps['lq_codesign_node_optimum']:.4g} with actuators on nodes, best found at {where} "
        f"(design gap on nodes {node_gap})" in out
    )
    assert gaps["lq_codesign_node_optimum"] <= gaps["lq_optimum"] * (1 + 1e-9)
    # the placement's share, exact: V(a) over V* and over V_nodes
    for key, best in (
        ("placement_gap", "lq_codesign_optimum"),
        ("placement_gap_nodes", "lq_codesign_node_optimum"),
    ):
        expected = gaps["lq_optimum"] / gaps[best] - 1
        assert gaps[key] == pytest.approx(expected, rel=1e-12) and gaps[key] >= -1e-9
    assert f"{cli._exact_percent(gaps['placement_gap'])} above the best layout's" in out
    assert cli._exact_percent(-1e-14) == "+0.00 %" and cli._exact_percent(0.0123) == "+1.23 %"
    # the LQ optimum is the least objective any policy reaches with these actuators, and the
    # co-design's the least over positions too (up to the Monte Carlo error of the trained one)
    assert gaps["lq_codesign_optimum"] <= gaps["lq_optimum"]
    assert gaps["policy_gap_paired"] > -4 * gaps["policy_gap_paired_se"]
    assert gaps["design_gap"] >= gaps["policy_gap"]
    # the paired gap beside the LQR's own Monte Carlo mean, from which it is computed
    policy = cli._percent(gaps["policy_gap_paired"], gaps["policy_gap_paired_se"])
    assert (
        f"the LQR at these actuators {gaps['lq_optimum_monte_carlo']:.4g} ± "
        f"{gaps['lq_optimum_monte_carlo_se']:.2g} on the same noise, exactly "
        f"{gaps['lq_optimum']:.4g} (policy gap {policy}, paired)" in out
    )
    starts = gaps["lq_codesign_start_values"]
    assert f"best LQ co-design found ({len(starts)} starts, {min(starts):.4g} to" in out


def test_a_gap_prints_its_standard_error_to_two_digits_and_its_value_to_as_many_decimals():
    assert cli._percent(0.042, 0.00043) == "+4.200 % ± 0.043"  # was "+4.2 % ± 0.0"
    assert cli._percent(0.00012, 0.00043) == "+0.012 % ± 0.043"
    assert cli._percent(0.5, 0.013) == "+50.0 % ± 1.3"
    assert cli._percent(0.5, 1.2) == "+50.0 % ± 120.0"  # never scientific
    assert cli._percent(0.0, 0.0) == "+0.0 % ± 0.0"  # the LQR against itself


@pytest.mark.slow
def test_the_lq_baseline_refuses_a_nonlinear_problem(tmp_path, capsys):
    out = tmp_path / "burgers"
    argv = ["train", "burgers1d", "--out", str(out), "--devices", "1", "--quiet", "--no-eval"]
    argv += ["--iterations", "1", "--rollouts", "4", "--set", "n_points=16", "hidden=[4]"]
    assert cli.main(argv) == 0
    assert cli.main(["eval", str(out), "--baseline", "lqr", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "baseline 'lqr' needs a linear-quadratic problem" in err[0]
    assert not list(out.glob("eval-*"))


@pytest.mark.slow
@pytest.mark.skipif(available_cores() < 2, reason="needs 2 cores to train on 2 CPU devices")
def test_eval_and_plot_split_the_evaluation_over_the_devices_the_training_had(tmp_path):
    """A run trained on 2 CPU devices: a fresh stso eval --seed 0, and stso plot of the run
    without its evaluation, write the numbers its training's evaluation wrote, to the bit (on
    1 device the sums round otherwise)."""
    out = tmp_path / "run"
    argv = ["train", "heat1d", "--out", str(out), "--devices", "2", "--quiet"]

    def stso_(*args):
        done = subprocess.run([*_stso(), *args], capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr

    stso_(*argv, "--iterations", "4", "--rollouts", "8", "--set", *TINY)
    summary = json.loads((out / "summary.json").read_text())
    stso_("eval", str(out), "--quiet")
    again = json.loads((out / "eval-seed0.json").read_text())
    trained = Evaluation.load(out / "evaluation.npz")
    (out / "evaluation.npz").unlink()  # as after a signal during the evaluation
    stso_("plot", str(out))
    for name, value in summary.items():
        if name.startswith(("state_cost", "control_effort", "objective")):
            assert again[name] == value, name
    redone = Evaluation.load(out / "evaluation.npz")
    for system in ("controlled", "uncontrolled"):
        for field in ("state_cost", "effort_per_actuator", "state_mean", "state_std"):
            a, b = getattr(trained, system), getattr(redone, system)
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)


CLASHING_PROBLEM = """
import dataclasses

@dataclasses.dataclass(frozen=True)
class LabConfig:
    seed: int = 7
    iterations: int = 3

def build(config: LabConfig):
    raise AssertionError("not built here")
"""


def test_flags_name_training_fields_where_the_problem_has_fields_of_the_same_name(tmp_path):
    """A problem config with its own seed and iterations: --seed and --iterations are the
    training's, --set problem.X and --set train.X are two fields (no false 'given twice'),
    and a bare --set X that both configs have is refused with how to write either."""
    from stso_jax.training.run_config import RunConfig

    path = tmp_path / "clash_lab.py"
    path.write_text(CLASHING_PROBLEM)
    reference = f"{path}:build"

    def configured(*argv):
        args = cli.build_parser().parse_args(["train", reference, *argv])
        return RunConfig.default(reference).with_overrides(cli._overrides(args))

    config = configured("--seed", "3", "--iterations", "5")
    assert (config.train.seed, config.train.iterations) == (3, 5)
    assert (config.problem_config.seed, config.problem_config.iterations) == (7, 3)
    config = configured("--set", "train.iterations=5", "problem.iterations=2", "problem.seed=1")
    assert config.train.iterations == 5 and config.problem_config.iterations == 2
    assert config.problem_config.seed == 1
    with pytest.raises(cli.UsageError, match="iterations is given twice"):
        configured("--iterations", "5", "--set", "train.iterations=6")
    with pytest.raises(ValueError, match=r"write problem.seed or train.seed .*'train.seed'"):
        configured("--set", "seed=2")
