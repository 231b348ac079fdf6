"""What a run directory guarantees (docs/reliability.md): one writer, atomic files, exact exit
codes, a checkpoint on every signal, a fallback from a damaged checkpoint, one-line errors for
bad input."""

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import types
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest

import stso_jax as stso
from stso_jax import _files, cli
from stso_jax.training import checkpoints as checkpoints_module
from stso_jax.training.run_dir import RunDirectory

TINY = [
    "n_points=8",
    "dt=0.1",
    "horizon=0.5",
    "hidden=[8]",
    "n_actuators=2",
    "eval_rollouts=16",
    "checkpoint_every=2",
]


def tiny_with(*items):
    """TINY with ``items`` (``FIELD=VALUE``) in place of its own of those fields (``--set`` of
    one field twice is refused)."""
    fields = {item.split("=")[0] for item in items}
    return [t for t in TINY if t.split("=")[0] not in fields] + list(items)


def train_args(out, *extra):
    return ["train", "heat1d", "--out", str(out), "--devices", "1", "--quiet", *extra]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "heat1d"
    assert cli.main(train_args(out, "--iterations", "4", "--rollouts", "8", "--set", *TINY)) == 0
    return out


@pytest.fixture
def run_copy(finished, tmp_path):
    return Path(shutil.copytree(finished, tmp_path / "copy"))


# what the held-out evaluation of the tiny runs here warns of (they train a few iterations)
DESIGN_WARNINGS = ("is not below the uncontrolled one", "ended at one place")


def error_lines(capsys) -> list[str]:
    """stderr's lines but the warnings about a poor design."""
    lines = capsys.readouterr().err.strip().splitlines()
    return [line for line in lines if not any(w in line for w in DESIGN_WARNINGS)]


def one_line(capsys) -> str:
    err = error_lines(capsys)
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


def _stso():
    script = Path(sys.executable).with_name("stso")
    return [str(script)] if script.exists() else [sys.executable, "-m", "stso_jax.cli"]


def _start(out, *extra):
    argv = [*_stso(), *train_args(out, "--iterations", "100000", "--rollouts", "8")]
    return subprocess.Popen(
        [*argv, "--set", *tiny_with("checkpoint_every=20"), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_checkpoint(process, out, timeout=120):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and process.poll() is None:
        if RunDirectory(out).has_checkpoint():
            return
        time.sleep(0.1)
    process.kill()
    pytest.fail(f"no checkpoint within {timeout} s: {process.communicate()}")


# -- one writer -----------------------------------------------------------------------------


@pytest.mark.slow
def test_force_against_a_live_run_is_refused_and_a_hangup_checkpoints_it(tmp_path, capsys):
    """A live run in a subprocess (it compiles for a few seconds): slow."""
    out = tmp_path / "run"
    process = _start(out)
    try:
        _wait_for_checkpoint(process, out)
        config = (out / "config.json").read_bytes()
        assert cli.main(train_args(out, "--force", "--set", *TINY)) == 2
        line = one_line(capsys)
        assert f"is in use by pid {process.pid}" in line and "another --out" in line
        assert (out / "config.json").read_bytes() == config
        assert RunDirectory(out).has_checkpoint()
        # a new run there (no --force) is told who holds it, not sent to --resume
        assert cli.main(train_args(out, "--set", *TINY)) == 2
        line = one_line(capsys)
        assert f"is in use by pid {process.pid}" in line and "--resume" not in line
        # another command that writes the run is refused as well (it has no --out to change)
        assert cli.main(["eval", str(out)]) == 2
        line = one_line(capsys)
        assert f"pid {process.pid}" in line and "choose another --out" not in line
        # a reader is told the run is training, not sent to a command that would be refused
        assert f"pid {process.pid}" in RunDirectory(out).in_use_by()
        assert cli.main(["compare", str(out), str(out)]) == 2
        line = one_line(capsys)
        assert f"in use by pid {process.pid}" in line and "--rollouts R" in line
        process.send_signal(signal.SIGHUP)  # the terminal closed: checkpoint and stop
        stdout, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, stderr
    assert "interrupted (SIGHUP)" in stdout and "Traceback" not in stderr
    done = len(RunDirectory(out).read_metrics()["iteration"])
    assert (out / "checkpoints" / str(done)).is_dir()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["iterations"] == done
    assert RunDirectory(out).in_use_by() is None
    # the lock went with the process: the directory can be overwritten now
    assert cli.main(train_args(out, "--force", "--iterations", "2", "--set", *TINY)) == 0


def test_a_writer_is_not_refused_for_a_readers_look_at_the_lock(tmp_path):
    """stso status, compare and load_run ask who holds a run by taking a shared lock for an
    instant; a writer that starts in that instant waits for it instead of being refused."""
    import fcntl
    import threading

    run = RunDirectory(tmp_path / "run")
    with run.open("new"):
        pass  # the lock file exists now
    with open(tmp_path / "run" / ".lock") as looking:
        fcntl.flock(looking.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)  # a reader, mid-look
        threading.Timer(0.1, fcntl.flock, (looking.fileno(), fcntl.LOCK_UN)).start()
        with run.open("resume" if run.holds_run() else "force"):
            assert run.held
    # a writer's lock is not an instant: refused, naming it
    other = RunDirectory(tmp_path / "run")
    with (
        run.open("force"),
        pytest.raises(stso.training.run_dir.RunBusyError, match="in use by pid"),
    ):
        with other.open("force"):
            pass


def test_the_temporary_files_of_a_killed_write_are_removed_by_the_next_writer(tmp_path):
    """kill -9 while summary.json or a figure is written leaves its temporary file beside it
    (atomic_path's .NAME.HEX.tmp.EXT); the next command that writes the run removes it."""
    run = RunDirectory(tmp_path / "run")
    run.figures.mkdir(parents=True)
    run.config.write_text('{"problem": "heat1d", "train_config": {"iterations": 4}}')
    left = [run.path / ".summary.json.0123456789ab.tmp.json"]
    left += [run.figures / ".spacetime.png.ba9876543210.tmp.png"]
    yours = [run.path / ".notes.tmp", run.figures / "draft.0123456789ab.tmp.png"]
    for path in left + yours:
        path.write_text("x")
    assert stso.run_status(run.path)["path"]  # a reader removes nothing
    assert all(path.is_file() for path in left)
    with run.open("update"):
        pass
    assert not any(path.exists() for path in left)
    assert all(path.is_file() for path in yours)


def test_force_deletes_the_runs_files_and_none_of_yours(tmp_path):
    """Only what a run writes goes: the eval files by their exact names, the figures the run
    lists (a run from before the list: the library's figure names); your notes beside them
    (eval-notes.md, figures/mine.svg, your own .png, a folder) stay."""
    run = tmp_path / "run"
    ours = ["config.json", "metrics.csv", "summary.json", "evaluation.npz", "starts.json"]
    ours += ["eval-seed1.json", "eval-seed2-best-r100.npz", "eval-seed0-step40.json"]
    ours += ["checkpoints/5/state", "figures/convergence.png", "figures/softlimb_rollout.gif"]
    yours = ["eval-notes.md", "notes.txt", "figures/mine.svg", "figures/drafts/a.png"]
    yours += ["figures/my_annotated.png"]
    for name in ours + yours:
        (run / name).parent.mkdir(parents=True, exist_ok=True)
        (run / name).write_text("x")
    RunDirectory(run).delete_run_files()
    left = sorted(str(p.relative_to(run)) for p in run.rglob("*") if p.is_file())
    assert left == sorted(yours)
    only_figures = tmp_path / "figures-only"
    (only_figures / "figures").mkdir(parents=True)
    (only_figures / "figures" / "spacetime.png").write_text("x")
    RunDirectory(only_figures).delete_run_files()
    assert not (only_figures / "figures").exists()  # emptied, so removed

    # a run that lists its figures: only those go, your own .png beside them stays
    listed = RunDirectory(tmp_path / "listed")
    listed.figures.mkdir(parents=True)
    for name in ("convergence.png", "rollout.gif", "my_annotated.png", "elsewhere.png"):
        (listed.figures / name).write_text("x")
    listed.record_figures([listed.figures / "convergence.png", tmp_path / "elsewhere.png"], 4)
    listed.record_figures([listed.figures / "rollout.gif"], 6)  # stso plot again: added
    assert listed.read_figure_list() == ["convergence.png", "rollout.gif"]
    # of the design the figures were last drawn of
    assert listed.figures_of(6) and not listed.figures_of(4)
    (listed.figures / "rollout.gif").rename(listed.figures / "rollout.gif.bak")
    assert not listed.figures_of(6)  # one is missing
    (listed.figures / "rollout.gif.bak").rename(listed.figures / "rollout.gif")
    listed.delete_run_files()
    assert sorted(p.name for p in listed.figures.iterdir()) == ["elsewhere.png", "my_annotated.png"]
    # a list with a path in it deletes nothing outside figures/, nor a folder in it
    names = '["../notes.txt", "..", ".", 5, "a/b.png", "drafts"]'
    (listed.figures / "figures.json").write_text(f'{{"figures": {names}}}')
    (listed.path / "notes.txt").write_text("x")
    (listed.figures / "drafts").mkdir()
    (listed.figures / "drafts" / "a.png").write_text("x")
    assert listed.read_figure_list() == ["drafts"]
    listed.delete_run_files()
    assert (listed.path / "notes.txt").is_file() and (listed.figures / "drafts" / "a.png").is_file()


# -- exit codes and signals -----------------------------------------------------------------


@pytest.mark.slow
def test_a_signal_right_after_a_checkpoint_is_committed_exits_130(tmp_path, monkeypatch, capsys):
    real_save = checkpoints_module.Checkpoints.save

    def save_then_signal(self, step, *args, **kwargs):
        saved = real_save(self, step, *args, **kwargs)
        if saved and step == 2:  # the moment checkpoint 2 is committed
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGTERM)  # and a second one, as an impatient user
        return saved

    monkeypatch.setattr(checkpoints_module.Checkpoints, "save", save_then_signal)
    out = tmp_path / "run"
    status = cli.main(train_args(out, "--iterations", "50", "--rollouts", "8", "--set", *TINY))
    assert status == 130
    out_text = capsys.readouterr().out
    assert "interrupted (SIGTERM) after 2 iterations" in out_text
    with checkpoints_module.Checkpoints(out / "checkpoints") as ckpt:
        assert ckpt.all_steps() == [2]
    assert cli.main(["train", "--resume", str(out), "--no-eval"]) == 0


@pytest.mark.slow
def test_a_signal_during_the_screening_of_starts_exits_130_and_resume_runs_it_from_the_start(
    tmp_path, monkeypatch, capsys
):
    from stso_jax.training import starts

    real_screen = starts.screen

    def screen_then_signal(*args, **kwargs):
        calls = []

        def signal_on_third_step(metrics):
            calls.append(None)
            if len(calls) == 3:
                os.kill(os.getpid(), signal.SIGTERM)

        return real_screen(*args, **{**kwargs, "on_step": signal_on_third_step})

    monkeypatch.setattr(starts, "screen", screen_then_signal)
    out = tmp_path / "run"
    argv = train_args(out, "--iterations", "6", "--rollouts", "8", "--set", *TINY)
    assert cli.main([*argv, "starts=2", "start_iterations=3"]) == 130
    printed = capsys.readouterr().out
    assert "interrupted (SIGTERM) while screening 2 starts, before iteration 0" in printed
    assert f"continue with: stso train --resume {out}" in printed
    assert not RunDirectory(out).has_checkpoint()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["iterations"] == 0
    # resuming screens again, from the start, and ends where an uninterrupted run ends
    monkeypatch.setattr(starts, "screen", real_screen)
    assert cli.main(["train", "--resume", str(out), "--quiet", "--no-eval"]) == 0
    straight = tmp_path / "straight"
    argv = train_args(straight, "--iterations", "6", "--rollouts", "8", "--set", *TINY)
    assert cli.main([*argv, "starts=2", "start_iterations=3", "--no-eval"]) == 0
    screened = [json.loads((d / "starts.json").read_text()) for d in (out, straight)]
    assert [(s["chosen"], s["scores"]) for s in screened] == [
        (screened[1]["chosen"], screened[1]["scores"])
    ] * 2
    a, b = stso.load_run(out), stso.load_run(straight)
    for x, y in zip(jax.tree.leaves(a.design), jax.tree.leaves(b.design)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow
@pytest.mark.parametrize(
    "iterations, max_skips, says",
    [
        (10, 1, "stopped at iteration 1: the loss was not finite"),
        # the end comes before the guard gives up: still no design to keep, not 'completed'
        (2, 5, "ended at iteration 1: the loss was not finite in every iteration of the run"),
    ],
)
def test_a_run_whose_loss_is_never_finite_exits_1_and_writes_valid_json(
    tmp_path, capsys, iterations, max_skips, says
):
    out = tmp_path / "run"
    argv = train_args(out, "--iterations", str(iterations), "--rollouts", "8", "--set", *TINY)
    assert cli.main([*argv, "actuator_gain=1e39", f"max_skips={max_skips}"]) == 1
    err = capsys.readouterr().err
    assert says in err and "none is kept" in err
    assert "the uncontrolled system is finite on iteration 0's 8 rollouts" in err  # gain 1e39
    summary = json.loads((out / "summary.json").read_text())  # strict JSON: no NaN
    assert summary["status"] == "non_finite" and summary["checkpoint_latest"] is None
    text = (out / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert cli.main(["eval", str(out)]) == 2
    assert "holds no checkpoint" in one_line(capsys)


# -- atomic files ---------------------------------------------------------------------------


def test_a_failing_write_leaves_the_previous_file_and_no_partial_one(tmp_path, monkeypatch):
    target = tmp_path / "summary.json"
    _files.write_json(target, {"a": 1.0, "b": float("nan")})
    assert json.loads(target.read_text()) == {"a": 1.0, "b": None}
    before = target.read_bytes()

    def full_disk(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(_files.os, "fsync", full_disk)
    with pytest.raises(_files.RunIOError, match=f"cannot write {target}: No space left"):
        _files.write_json(target, {"a": 2.0})
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


@pytest.mark.slow
def test_a_full_disk_during_eval_exits_74_and_writes_nothing(run_copy, monkeypatch, capsys):
    before = sorted(p.name for p in run_copy.iterdir())

    def full_disk(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(_files.os, "fsync", full_disk)
    assert cli.main(["eval", str(run_copy), "--quiet"]) == 74
    line = one_line(capsys)
    assert "I/O error" in line and "No space left on device" in line
    assert sorted(p.name for p in run_copy.iterdir()) == before


@pytest.mark.slow
def test_an_io_error_while_resuming_is_what_the_summary_says_stopped_it(
    run_copy, monkeypatch, capsys
):
    """Exit 74, and summary.json says the I/O error (not 'killed?', which the session's start
    wrote in case it was), with the checkpoint it goes on from and the resume."""
    from stso_jax.training.checkpoints import Checkpoints

    def denied(self, step, *args, **kwargs):
        raise _files.RunIOError(errno.EACCES, f"cannot write checkpoint {step}: Permission denied")

    monkeypatch.setattr(Checkpoints, "save", denied)
    argv = ["train", "--resume", str(run_copy), "--iterations", "6", "--quiet"]
    assert cli.main(argv) == 74
    assert "Permission denied" in capsys.readouterr().err
    summary = json.loads((run_copy / "summary.json").read_text())
    assert summary["status"] == "interrupted" and "killed" not in summary["message"]
    assert summary["message"] == (
        "stopped by an I/O error after checkpoint 4 (cannot write checkpoint 6: Permission "
        f"denied); once that is fixed, continue with: stso train --resume {run_copy}"
    )


# -- damaged files --------------------------------------------------------------------------


def test_a_damaged_latest_checkpoint_falls_back_to_the_previous_one(run_copy, capsys):
    latest = run_copy / "checkpoints" / "4"
    for path in latest.rglob("*"):
        if path.is_file():
            path.write_bytes(b"\0" * 7)
    assert cli.main(["eval", str(run_copy), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "checkpoint 4" in err and "damaged" in err and "using checkpoint 2" in err
    assert "Traceback" not in err
    assert json.loads((run_copy / "eval-seed0.json").read_text())["checkpoint"] == 2
    # the summary is of checkpoint 4, which is gone: not done, and a resume goes on
    assert cli.main(["status", "--json", str(run_copy)]) == 0
    (status,) = json.loads(capsys.readouterr().out)
    assert not status["done"] and status["iterations"] == 2
    assert status["resume"] == f"stso train --resume {run_copy}"
    assert "summary is of checkpoint 4, which is gone" in status["message"]
    assert status["state_cost_ratio"] is None
    # stso plot would replace the record of the result with the older design's: refused
    summary = (run_copy / "summary.json").read_text()
    assert cli.main(["plot", str(run_copy)]) == 2
    line = one_line(capsys)
    assert "is of checkpoint 4, which is gone" in line and "stso train --resume" in line
    assert (run_copy / "summary.json").read_text() == summary


@pytest.mark.slow
def test_a_run_whose_last_checkpoint_was_lost_is_trained_to_the_same_result(run_copy, capsys):
    """The resume that stso status and stso plot name after a damaged last checkpoint: the
    lost iterations again, on the same keys, so the same design and held-out result."""
    summary = json.loads((run_copy / "summary.json").read_text())
    kept = [run_copy / "evaluation.npz", *(run_copy / "figures").glob("*.png")]
    written = {path: path.stat().st_mtime_ns for path in kept}
    for path in (run_copy / "checkpoints" / "4").rglob("*"):
        if path.is_file():
            path.write_bytes(b"\0" * 7)
    assert cli.main(["train", "--resume", str(run_copy), "--quiet"]) == 0
    assert "nothing to do" not in capsys.readouterr().out
    # the lost design's evaluation and figures are made again, of the design trained again
    assert all(path.stat().st_mtime_ns > written[path] for path in kept)
    again = json.loads((run_copy / "summary.json").read_text())
    assert again["status"] == "completed" and again["iterations"] == 4
    assert again["state_cost_ratio"] == summary["state_cost_ratio"]  # the same keys
    assert cli.main(["status", "--json", str(run_copy)]) == 0
    (status,) = json.loads(capsys.readouterr().out)
    assert status["done"] and status["resume"] is None


@pytest.mark.slow
def test_plot_and_compare_draw_past_cut_files_with_warnings(run_copy, tmp_path, capsys):
    """A cut evaluation.npz is evaluated again, a cut summary.json written afresh from the
    checkpoint (as after a kill), and a run whose metrics.csv is damaged has no curve in a
    comparison's figure: warnings, exit 0, no traceback."""
    evaluation = (run_copy / "evaluation.npz").read_bytes()
    (run_copy / "evaluation.npz").write_bytes(evaluation[:500])
    summary = (run_copy / "summary.json").read_text()
    (run_copy / "summary.json").write_text(summary[:40])
    assert cli.main(["plot", str(run_copy)]) == 0
    err = capsys.readouterr().err
    assert "is not a readable evaluation" in err and "evaluating the run again" in err
    assert "taken as missing" in err and "Traceback" not in err
    fresh = json.loads((run_copy / "summary.json").read_text())
    assert fresh["status"] == "completed" and fresh["state_cost_ratio"] > 0
    other = Path(shutil.copytree(run_copy, tmp_path / "other"))
    (other / "metrics.csv").write_text("iteration,loss\ngarbage,row,more\n")
    figure = tmp_path / "curves.png"
    assert cli.main(["compare", str(run_copy), str(other), "--plot", str(figure)]) == 0
    err = capsys.readouterr().err
    assert f"{other} has no curve" in err and "Traceback" not in err and figure.is_file()


def test_an_error_no_other_code_describes_exits_70_with_its_traceback(monkeypatch, capsys):
    def broken(args):
        raise RuntimeError("a bug")

    monkeypatch.setattr(cli, "cmd_list", broken)
    assert cli.main(["list"]) == 70
    err = capsys.readouterr().err
    assert "Traceback" in err and "RuntimeError: a bug" in err
    assert err.strip().splitlines()[-1].startswith("stso list: error: unexpected error")


@pytest.mark.slow
def test_a_reader_of_a_run_changes_none_of_its_checkpoints(run_copy, monkeypatch):
    # load_run holds no lock (the run may be training in another process): a checkpoint it
    # cannot read is skipped with a warning and left where it is, for the writer to handle
    checkpoints = run_copy / "checkpoints"
    for path in (checkpoints / "4" / "state").rglob("*"):
        if path.is_file() and path.parent.name == "d":  # the arrays, not the metadata
            path.write_bytes(b"\0" * 7)
    with pytest.warns(
        checkpoints_module.CheckpointWarning, match="left as it is, using checkpoint 2"
    ):
        assert stso.load_run(run_copy).checkpoint == 2
    assert sorted(p.name for p in checkpoints.iterdir()) == ["2", "4"]
    # nor does a Trainer's restore in a process that does not hold the run (a notebook
    # beside the training): another process's save under way stays
    (checkpoints / "6.orbax-checkpoint-tmp").mkdir()
    run = stso.load_run(run_copy, checkpoint=2)
    trainer = stso.Trainer(run.problem, run.config.train, run_dir=run_copy)
    with pytest.warns(checkpoints_module.CheckpointWarning, match="left as it is"):
        assert int(trainer.restore()[0].iteration) == 2
    assert sorted(p.name for p in checkpoints.iterdir()) == ["2", "4", "6.orbax-checkpoint-tmp"]
    (checkpoints / "6.orbax-checkpoint-tmp").rmdir()

    # a checkpoint the writer deletes (its rotation) while a reader reads it: the next older
    restore = checkpoints_module.Checkpoints._restore

    def rotated_away(self, target, step):
        if step == 4:
            shutil.rmtree(self.directory / "4")
            raise FileNotFoundError(self.directory / "4")
        return restore(self, target, step)

    monkeypatch.setattr(checkpoints_module.Checkpoints, "_restore", rotated_away)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert stso.load_run(run_copy).checkpoint == 2
    assert sorted(p.name for p in checkpoints.iterdir()) == ["2"]


def test_plot_draws_what_it_can_without_metrics_or_with_a_cut_last_row(run_copy, capsys):
    metrics = run_copy / "metrics.csv"
    metrics.write_text(metrics.read_text()[:-15])  # a half row, as an older version could leave
    assert cli.main(["plot", str(run_copy)]) == 0
    assert "convergence.png" in capsys.readouterr().out
    assert len(RunDirectory(run_copy).read_metrics()["iteration"]) == 3
    metrics.unlink()
    assert cli.main(["plot", str(run_copy)]) == 0
    out, err = capsys.readouterr()
    assert "spacetime.png" in out and "convergence.png" not in out
    assert "no metrics.csv" in err


# -- bad input: one line, exit 2, nothing compiled --------------------------------------------


@pytest.mark.parametrize(
    "extra, field",
    [
        (["--seed", str(2**64)], "seed"),
        (["--devices", "1000"], "devices"),
        (["--rollouts", "100000000", "--set", "horizon=1000"], "rollouts"),
        (["--set", "regions=[[0.2, 0.3, NaN]]"], "regions"),
        (["--iterations", str(2**40)], "iterations"),
    ],
)
def test_bad_numbers_exit_2_with_one_line(tmp_path, capsys, extra, field):
    out = tmp_path / "run"
    devices = [] if field == "devices" else ["--devices", "1"]
    argv = ["train", "heat1d", "--out", str(out), "--quiet", *devices, *extra]
    assert cli.main(argv) == 2
    assert field in one_line(capsys)


def test_bad_files_and_paths_exit_2_with_one_line(tmp_path, finished, capsys):
    not_object = tmp_path / "list.json"
    not_object.write_text("[1, 2]")
    assert cli.main(["train", "--config", str(not_object)]) == 2
    assert "must hold a JSON object" in one_line(capsys)
    stored = json.loads((finished / "config.json").read_text())
    bad_name = tmp_path / "bad_name.json"
    bad_name.write_text(json.dumps({**stored, "problem": 5}))
    assert cli.main(["train", "--config", str(bad_name)]) == 2
    assert "problem must be a name or a reference" in one_line(capsys)
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for out in (a_file, a_file / "below"):
        assert cli.main(train_args(out, "--set", *TINY)) == 2
        assert "file" in one_line(capsys)
    assert cli.main(["eval", str(tmp_path)]) == 2
    assert "not a run directory" in one_line(capsys)


@pytest.mark.slow
def test_an_older_versions_run_warns_and_says_why_it_does_not_load(finished, tmp_path, capsys):
    old = tmp_path / "old"
    shutil.copytree(finished, old)
    stored = json.loads((old / "config.json").read_text())
    stored["stso_jax_version"] = "0.1.0"
    (old / "config.json").write_text(json.dumps(stored))
    assert cli.main(["eval", str(old), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "written by stso_jax 0.1.0; this is " + stso.__version__ in err
    del stored["train_config"]["optimizer"]
    stored["train_config"]["policy_lr"] = 0.01  # the layout before optimizer was nested
    (old / "config.json").write_text(json.dumps(stored))
    assert cli.main(["eval", str(old), "--quiet", "--overwrite"]) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "written by stso_jax 0.1.0" in line and "does not load" in line


@pytest.mark.slow
def test_a_signal_while_compiling_exits_130_and_resume_runs_the_run_from_the_start(
    tmp_path, monkeypatch, capsys
):
    from stso_jax.training import trainer

    compile_update = trainer._Loop.compile

    def interrupted(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(trainer._Loop, "compile", interrupted)
    out = tmp_path / "run"
    argv = train_args(out, "--iterations", "2", "--rollouts", "8", "--set", *TINY)
    assert cli.main([*argv, "--no-eval"]) == 130
    printed = capsys.readouterr().out
    assert "while compiling the update, before iteration 0; nothing new was saved" in printed
    assert f"continue with: stso train --resume {out}" in printed
    # a real signal waits for the compile to end (stopping XLA's lowering midway crashed the
    # interpreter as it exited, exit 139), then stops the same way
    compiled = []

    def signalled(self):
        os.kill(os.getpid(), signal.SIGINT)
        compiled.append(compile_update(self))
        return compiled[-1]

    monkeypatch.setattr(trainer._Loop, "compile", signalled)
    assert cli.main(["train", "--resume", str(out), "--quiet", "--no-eval"]) == 130
    assert len(compiled) == 1
    assert "interrupted (SIGINT) while compiling the update" in capsys.readouterr().out
    assert not RunDirectory(out).has_checkpoint()
    monkeypatch.setattr(trainer._Loop, "compile", compile_update)
    assert cli.main(["train", "--resume", str(out), "--quiet", "--no-eval"]) == 0
    assert stso.load_run(out).checkpoint == 2


def test_a_refused_run_leaves_no_directory_behind(tmp_path, capsys):
    out = tmp_path / "never"
    # refused after the problem is built: more memory than any machine here has
    argv = train_args(out, "--rollouts", "100000000", "--set", *TINY)
    assert cli.main(argv) == 2
    assert "GiB for the states a training step keeps" in one_line(capsys)
    assert not out.exists()


def test_run_files_are_as_readable_as_any_new_file(tmp_path):
    mask = os.umask(0o027)
    try:
        _files.write_json(tmp_path / "summary.json", {"a": 1})
        _files.write_text(tmp_path / "metrics.csv", "a\n1\n")
    finally:
        os.umask(mask)
    for name in ("summary.json", "metrics.csv"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o640, name


def test_a_resumed_run_changes_its_iterations_only_at_constant_learning_rates(tmp_path):
    from stso_jax.training.fingerprint import resumed_config
    from stso_jax.training.run_config import RunConfig

    stored = RunConfig.default("heat1d").with_overrides({"iterations": 10, "lr_schedule": "cosine"})
    (tmp_path / "checkpoints" / "4").mkdir(parents=True)  # 4 iterations done
    run_dir = RunDirectory(tmp_path)
    with pytest.raises(ValueError, match="iterations cannot change .* lr_schedule='cosine'"):
        resumed_config(stored, {"iterations": 20}, run_dir)
    assert resumed_config(stored, {"iterations": 10}, run_dir).train.iterations == 10
    constant = stored.with_overrides({"lr_schedule": "constant"})
    for iterations in (4, 6, 20):  # fewer than planned, not fewer than done
        assert resumed_config(constant, {"iterations": iterations}, run_dir).train.iterations == (
            iterations
        )
    with pytest.raises(ValueError, match="iterations must be >= 4"):
        resumed_config(constant, {"iterations": 3}, run_dir)
    # a dict-valued field is compared whole: no entry may come or go
    rates = constant.with_overrides({"learning_rates": {"gain": 0.1}})
    for value in ({}, {"gain": 0.1, "other": 5.0}):
        with pytest.raises(ValueError, match="optimizer.learning_rates cannot change"):
            resumed_config(rates, {"learning_rates": value}, run_dir)


def test_a_run_that_needs_more_memory_than_is_free_is_refused_before_it_starts(
    tmp_path, monkeypatch
):
    from stso_jax.problems import registry
    from stso_jax.problems.heat1d import Heat1DConfig
    from stso_jax.training import preflight

    monkeypatch.setattr(preflight, "available_memory", lambda: 2**30)  # 1 GiB free
    small = dict(n_points=8, dt=0.1, horizon=0.5)
    # per rollout 5 steps x (8 states + 8 noise values) x 4 bytes, 4 times that without remat
    out = tmp_path / "big"
    with pytest.raises(ValueError, match=r"rollouts=1048576 needs about 1\.25 GiB .* 1\.0 GiB"):
        stso.train("heat1d", out=out, rollouts=2**20, remat=False, progress=False, **small)
    assert not out.exists()
    problem = registry.build("heat1d", Heat1DConfig(**small))
    preflight.check_memory(problem, stso.TrainConfig(rollouts=2**20, remat=True))  # 0.3 GiB
    # a policy too large to hold with its gradient and Adam's moments: refused before a
    # parameter is allocated (its first design's initialisation aborted the process in XLA):
    # 8 inputs x 1e8 + 1e8 biases + 1e8 x 4 outputs, 16 bytes each
    huge = registry.build("heat1d", Heat1DConfig(**small, hidden=(10**8,)))
    with pytest.raises(ValueError, match=r"the design has 1\.3e\+09 parameters .* 19\.4 GiB"):
        preflight.check_memory(huge, stso.TrainConfig(rollouts=2))


def test_a_design_worse_than_no_control_or_with_actuators_at_one_place_is_warned_about():
    from stso_jax.grid import Grid
    from stso_jax.problems import registry
    from stso_jax.problems.heat1d import Heat1DConfig
    from stso_jax.training.summary import warn_about_design

    problem = registry.build("heat1d", Heat1DConfig(n_points=8, dt=0.1, horizon=0.5))
    dx = problem.grid.dx  # nodes at 1/9, 2/9, ...

    def held_out(ratio, positions):
        return types.SimpleNamespace(ratio=ratio, position=np.asarray(positions)[:, None])

    def warned(problem, ratio, positions) -> list[str]:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            warn_about_design(problem, held_out(ratio, positions), stacklevel=2)
        assert all(w.filename == __file__ for w in caught)  # named at the caller's line
        return [str(w.message) for w in caught]

    assert warned(problem, 0.4, [2 * dx, 3 * dx]) == []  # a good design: silence
    (message,) = warned(problem, 1.33, [2 * dx, 5 * dx])
    assert "not below the uncontrolled one (ratio 1.33)" in message
    assert "grew far beyond" not in message
    # a hundredfold is more often growth than poor training: the message says what to check
    (message,) = warned(problem, 5.9e11, [2 * dx, 5 * dx])
    assert "(ratio 5.9e+11): most often the controlled rollouts grew far beyond" in message
    assert "smaller dt" in message and "zero_init_output=True" in message
    # an uncontrolled cost of 0 (ratio inf) is no sign of growth
    (message,) = warned(problem, np.inf, [2 * dx, 5 * dx])
    assert "(ratio inf): this design does worse than no control" in message
    # within half a spacing, whichever nodes they would snap to; not at 0.6 of one
    (message,) = warned(problem, 0.4, [2.55 * dx, 2.95 * dx])
    assert message.startswith("actuators 0 and 1 ended at one place")
    assert warned(problem, 0.4, [2.4 * dx, 3.0 * dx]) == []
    # every pair, in one warning
    (message,) = warned(problem, 0.4, [2 * dx, 5 * dx, 2 * dx, 9 * dx, 5 * dx])
    assert message.startswith("actuators 0 and 2, 1 and 4 ended at one place")
    # on a ring (spacing 1/16) the shorter way round: 0.01 and L - 0.005 are 0.015 apart
    ring_grid = Grid((16,), (1.0,), "periodic")
    ring = types.SimpleNamespace(actuation=types.SimpleNamespace(grid=ring_grid))
    assert len(warned(ring, 0.4, [0.01, 0.995])) == 1
    assert warned(ring, 0.4, [0.01, 0.5]) == []


def test_a_run_the_guard_stopped_is_not_resumed_into_the_same_divergence(run_copy, capsys):
    """A retry-on-failure wrapper would add an update per retry and rotate the last good
    checkpoint away; a run trained to the end whose evaluation diverged may go on."""
    path = run_copy / "summary.json"
    summary = json.loads(path.read_text())
    path.write_text(json.dumps({**summary, "status": "non_finite", "iterations": 2}))
    assert cli.main(["train", "--resume", str(run_copy), "--quiet"]) == 2
    said = one_line(capsys)  # quoting the run's message: what went wrong says what to change
    assert f"stopped non_finite after 2 iterations (summary.json: {summary['message']})" in said
    assert json.loads(path.read_text())["iterations"] == 2  # nothing written


@pytest.mark.slow
def test_a_resume_that_dies_leaves_no_completed_summary_of_the_earlier_session(run_copy):
    """A kill -9 while a resume extends a completed run: summary.json must not go on saying
    completed (a sweep's 'is it done?' would skip the run)."""

    def crash(iteration, row, state):
        raise RuntimeError("the node went down")

    with pytest.raises(RuntimeError, match="the node went down"):
        stso.train(out=run_copy, resume=True, iterations=6, progress=False, callback=crash)
    summary = json.loads((run_copy / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["iterations"] == 4
    assert summary["message"].startswith("resumed toward 6 iterations, and stopped before")
    result = stso.train(out=run_copy, resume=True, iterations=6, progress=False, plot=False)
    assert result.summary["status"] == "completed" and result.summary["iterations"] == 6


def test_a_field_of_the_problem_named_as_a_resumable_one_does_not_change(tmp_path):
    from stso_jax.training.fingerprint import resumed_config
    from stso_jax.training.run_config import RunConfig

    path = tmp_path / "solver.py"
    path.write_text(
        "import dataclasses\n\n\n@dataclasses.dataclass(frozen=True)\nclass SolverConfig:\n"
        "    iterations: int = 3\n\n\ndef build(config: SolverConfig):\n    raise AssertionError\n"
    )
    stored = RunConfig.default(f"{path}:build")
    run_dir = RunDirectory(tmp_path / "run")
    assert resumed_config(stored, {"train.iterations": 9}, run_dir).train.iterations == 9
    with pytest.raises(ValueError, match="^iterations cannot change when resuming .* training's"):
        resumed_config(stored, {"problem.iterations": 9}, run_dir)


@pytest.mark.slow
def test_a_scheduled_run_stopped_before_its_first_checkpoint_takes_other_iterations(tmp_path):
    """Nothing trained yet: the resume starts again, under the iterations it is given."""
    out = tmp_path / "cosine"
    tiny = ["--rollouts", "4", "--no-eval", "--set", *TINY, "lr_schedule=cosine"]
    assert cli.main(train_args(out, "--iterations", "2", *tiny)) == 0
    shutil.rmtree(out / "checkpoints")  # as if stopped while compiling
    original = (out / "config.json").read_text()
    edited = json.loads(original)  # both copies of a field: the record's digest is off
    record = edited["fingerprint"]["trained_with"]
    for config in (edited["problem_config"], record["problem_config"]):
        config["kappa"] = 5.0
    (out / "config.json").write_text(json.dumps(edited))
    assert cli.main(["train", "--resume", str(out), "--iterations", "3", "--quiet"]) == 2
    (out / "config.json").write_text(original)
    assert cli.main(["train", "--resume", str(out), "--iterations", "3", "--quiet"]) == 0
    stored = json.loads((out / "config.json").read_text())
    assert stored["fingerprint"]["trained_with"]["train_config"]["iterations"] == 3
    assert cli.main(["train", "--resume", str(out), "--iterations", "4", "--quiet"]) == 2


@pytest.mark.slow
def test_python_resumes_a_run_by_its_directory_alone(run_copy):
    result = stso.train(out=run_copy, resume=True, iterations=6, progress=False, plot=False)
    assert result.status == "completed" and result.iterations == 6
    assert result.summary["problem"] == "heat1d"


def test_too_few_devices_are_explained_by_their_cause(monkeypatch):
    from stso_jax.training import devices

    monkeypatch.setattr(devices, "_warned_devices", False)
    monkeypatch.setattr(devices, "configure_devices", lambda rollouts, devices: None)
    monkeypatch.setattr(devices, "cpu_only", lambda: True)
    monkeypatch.setattr(devices, "available_cores", lambda: 2)
    monkeypatch.setattr(devices, "rollout_device_count", lambda rollouts, devices: 1)
    with pytest.warns(UserWarning, match="rollouts=15 does not split evenly over them; a multiple"):
        devices.use_devices(15)
    monkeypatch.setattr(devices, "_warned_devices", False)
    with pytest.warns(UserWarning, match="JAX was started before stso_jax could split"):
        devices.use_devices(16)
    # both at once (24 rollouts split over at most 12 of 16 cores, but JAX runs on 1): the
    # early start is what costs most, so it is what the warning names
    monkeypatch.setattr(devices, "_warned_devices", False)
    monkeypatch.setattr(devices, "available_cores", lambda: 16)
    with pytest.warns(UserWarning, match="JAX was started before stso_jax could split"):
        devices.use_devices(24)


@pytest.mark.slow
def test_the_summary_holds_the_evaluation_of_the_latest_design_only(run_copy, monkeypatch):
    from stso_jax.evaluation import Evaluation
    from stso_jax.training import trainer

    def summary():
        return json.loads((run_copy / "summary.json").read_text())

    evaluated = summary()
    assert Evaluation.load(run_copy / "evaluation.npz").iteration == 4
    # stopped while compiling: nothing new trained, the design's evaluation stays
    compile_update = trainer._Loop.compile

    def interrupted(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(trainer._Loop, "compile", interrupted)
    assert cli.main(["train", "--resume", str(run_copy), "--quiet", "--iterations", "8"]) == 130
    kept = summary()
    assert kept["status"] == "interrupted" and kept["iterations"] == 4
    assert kept["state_cost_ratio"] == evaluated["state_cost_ratio"]
    monkeypatch.setattr(trainer._Loop, "compile", compile_update)

    # stopped after training on: the evaluation of iteration 4 is no longer the run's
    def stop_after_iteration_5(i, row, state):
        if i == 4:
            raise KeyboardInterrupt

    result = stso.train(
        out=run_copy, resume=True, progress=False, plot=False, callback=stop_after_iteration_5
    )
    assert result.status == "interrupted" and result.iterations == 5
    assert "state_cost_ratio" not in summary()
    # stso plot evaluates the latest design and adds it to the summary
    assert cli.main(["plot", str(run_copy)]) == 0
    renewed = summary()
    assert renewed["iterations"] == 5 and np.isfinite(renewed["state_cost_ratio"])
    assert Evaluation.load(run_copy / "evaluation.npz").iteration == 5
    positions = np.asarray(stso.load_run(run_copy).state.design["actuators"]["position"])
    np.testing.assert_allclose(renewed["actuator_positions"], positions.reshape(2, -1), rtol=1e-6)


@pytest.mark.slow
def test_a_run_stopped_at_once_or_during_its_evaluation_is_finished_by_stso_plot(
    run_copy, finished, monkeypatch, capsys
):
    from stso_jax.training import run as run_module
    from stso_jax.training import trainer

    def summary():
        return json.loads((run_copy / "summary.json").read_text())

    # Ctrl-C twice: the first stops the loop after its iteration, the second comes while the
    # last checkpoint is written; the session still says where it stopped
    fit, save = trainer.Trainer.fit, trainer._Loop.save

    def first_signal(self, *, resume=False):
        def at_6(i, row, state):
            if i == 6:
                os.kill(os.getpid(), signal.SIGINT)

        self.callback = at_6
        return fit(self, resume=resume)

    def second_signal(self, state):
        if int(state.iteration) == 7:
            os.kill(os.getpid(), signal.SIGINT)
        return save(self, state)

    monkeypatch.setattr(trainer.Trainer, "fit", first_signal)
    monkeypatch.setattr(trainer._Loop, "save", second_signal)
    argv = ["train", "--resume", str(run_copy), "--quiet", "--iterations", "8"]
    assert cli.main(argv) == 130
    assert "after 7 iterations; checkpoint 7 saved" in capsys.readouterr().out
    assert summary()["iterations"] == 7 and summary()["status"] == "interrupted"
    monkeypatch.undo()

    # a session stopped before it wrote its summary (signals during it): the message names
    # the checkpoint and what goes on from it; stso plot writes the summary compare reads
    def no_summary(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(run_module, "run_summary", no_summary)
    assert cli.main(["train", "--resume", str(run_copy), "--quiet", "--iterations", "8"]) == 130
    assert "\n".join(error_lines(capsys)) == (
        f"stso train: interrupted at once; checkpoint 8 in {run_copy} is kept; continue with: "
        f"stso plot {run_copy}"
    )
    assert summary()["iterations"] == 7
    monkeypatch.undo()
    assert cli.main(["plot", str(run_copy)]) == 0
    written = summary()
    assert written["iterations"] == 8 and written["status"] == "completed"
    assert written["message"] == "completed 8 iterations" and written["checkpoint_latest"] == 8
    assert np.isfinite(written["state_cost_ratio"])
    capsys.readouterr()
    assert cli.main(["compare", str(finished), str(run_copy)]) == 0

    # resuming a run trained to the end compiles nothing (it only evaluates)
    def not_again(self):
        raise AssertionError("compiled the update of a run with nothing left to train")

    monkeypatch.setattr(trainer._Loop, "compile", not_again)
    assert cli.main(["train", "--resume", str(run_copy), "--quiet", "--no-eval"]) == 0
    monkeypatch.undo()

    # trained to the end, stopped during the held-out evaluation: stso plot completes it
    monkeypatch.setattr(run_module, "_evaluate_trained", no_summary)
    assert cli.main(["train", "--resume", str(run_copy), "--quiet", "--iterations", "10"]) == 130
    assert summary()["status"] == "interrupted"
    assert summary()["message"] == (
        "trained all 10 iterations, then KeyboardInterrupt during the held-out evaluation or the "
        f"figures; finish both with: stso plot {run_copy}"
    )
    monkeypatch.undo()
    assert cli.main(["plot", str(run_copy)]) == 0
    done = summary()
    assert done["status"] == "completed" and done["message"] == "completed 10 iterations"
    assert done["iterations"] == 10 and np.isfinite(done["state_cost_ratio"])

    # one Ctrl-C in the last iteration: trained to the end, asked to stop, not evaluated
    def at_11(self, *, resume=False):
        self.callback = lambda i, row, state: (
            os.kill(os.getpid(), signal.SIGINT) if i == 11 else None
        )
        return fit(self, resume=resume)

    monkeypatch.setattr(trainer.Trainer, "fit", at_11)
    capsys.readouterr()
    assert cli.main(["train", "--resume", str(run_copy), "--quiet", "--iterations", "12"]) == 130
    assert capsys.readouterr().out.strip() == (
        "stso train: trained all 12 iterations, then SIGINT: not evaluated; "
        f"finish with: stso plot {run_copy}"
    )
    assert summary()["status"] == "interrupted" and "state_cost_ratio" not in summary()
    # stso plot finishes it, as stso train would have: a design that diverges on held-out
    # noise is not called completed
    from stso_jax.evaluation import Evaluation

    monkeypatch.setattr(Evaluation, "finite", property(lambda self: False))
    assert cli.main(["plot", str(run_copy)]) == 0
    assert summary()["status"] == "non_finite" and "not finite" in summary()["message"]


def test_reads_a_command_abandoned_are_collected_under_its_quiet_hook(monkeypatch):
    """orbax's reads of a damaged checkpoint's other arrays fail after the restore has given
    up on it, and their coroutines end in a reference cycle: collected at exit, under
    Python's default hook, each printed a traceback with a TensorStore spec (100 KB after a
    comparison's table). The command collects them before it gives the hook back."""
    import gc

    from stso_jax.training import checkpoints

    class Pending:
        def __await__(self):
            yield

    async def _read_array_index_and_device_put(box):
        try:
            await Pending()
        finally:
            raise Exception("Encountered error while reading array index")

    def abandon_a_read(args):
        checkpoints.abandoned_reads = True  # what a restore that gave up on one says
        box = []
        read = _read_array_index_and_device_put(box)
        box.append(read)  # a cycle: only the collector frees it
        read.send(None)
        return 0

    reported = []
    monkeypatch.setattr(sys, "unraisablehook", reported.append)
    monkeypatch.setattr(cli, "cmd_list", abandon_a_read)
    gc.disable()  # no collection but the command's own
    try:
        assert cli.main(["list"]) == 0
        gc.collect()
    finally:
        gc.enable()
    assert reported == [] and not checkpoints.abandoned_reads
