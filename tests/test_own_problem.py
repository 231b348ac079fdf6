"""A researcher's own problem goes the whole way: a file with a config dataclass and a factory,
trained, killed, resumed, evaluated and plotted through the command line by ``file.py:attr``;
the same through :func:`stso_jax.train` with a Problem object and with a registered factory.

Allen–Cahn on 16 cells (zero-flux ends), ``u_t = eps u_xx + u - u^3``, driven towards
``u = 0.8`` on the middle of the domain: a few iterations compile and run in seconds.
"""

import dataclasses
import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax import cli
from stso_jax.training.run_dir import RunDirectory

PROBLEM_FILE = textwrap.dedent(
    '''
    """Allen-Cahn, u_t = eps u_xx + u - u^3: hold u = 0.8 on the middle of the domain."""

    import dataclasses

    import jax.numpy as jnp

    import stso_jax as stso


    @dataclasses.dataclass(frozen=True)
    class AllenCahnConfig:
        """Allen-Cahn on [0, 1] with zero-flux ends.

        Attributes:
            n: grid cells.
            eps: diffusivity.
        """

        n: int = 16
        eps: float = 0.01
        dt: float = 0.05
        horizon: float = 0.5
        n_actuators: int = 2
        kappa: float = 100.0


    def build(config: AllenCahnConfig) -> stso.Problem:
        """Allen-Cahn: hold u = 0.8 on the middle of the domain."""
        grid = stso.Grid1D(config.n, 1.0, "neumann")
        spde = stso.SemilinearSPDE(
            grid,
            config.dt,
            linear=lambda x: config.eps * stso.laplacian(x[0], grid)[None] + x,
            nonlinear=lambda t, x: -(x**3),
            initial_state=lambda key: jnp.zeros((1, config.n)),
        )
        actuation = stso.GaussianActuation(grid, config.n_actuators, gain=5.0, width=0.1)
        cost = stso.region_tracking_cost(grid, [((0.3, 0.7), 0.8)], kappa=config.kappa)
        policy = stso.MLP(config.n_actuators, hidden=(8,))
        return stso.Problem(
            spde, actuation, policy, cost, horizon=config.horizon, rho=10.0, name="allen_cahn"
        )
    '''
)
SETTINGS = ["--rollouts", "8", "--devices", "1", "--quiet", "--set", "eps=0.02"]
SETTINGS += ["checkpoint_every=5", "eval_rollouts=16", "policy_lr=0.01"]


@pytest.fixture(scope="module")
def problem_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("lab") / "my_ac.py"
    path.write_text(PROBLEM_FILE)
    return path


def _stso():
    script = Path(sys.executable).with_name("stso")
    return [str(script)] if script.exists() else [sys.executable, "-m", "stso_jax.cli"]


def _designs_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow
def test_a_problem_file_trains_is_killed_resumes_evaluates_and_plots(problem_file, tmp_path):
    """Five processes (each compiles for a few seconds): slow."""
    reference = f"{problem_file}:build"
    # an uninterrupted run, in this process
    straight = tmp_path / "straight"
    argv = ["train", reference, "--out", str(straight), "--iterations", "60", *SETTINGS]
    assert cli.main([*argv, "--no-eval"]) == 0

    # the same run in its own process, named by a relative path through "..", killed
    # (SIGKILL: no chance to save) once it has written checkpoints, then resumed to the end
    # from another working directory (where that path names nothing)
    cut = tmp_path / "cut"
    below = problem_file.parent / "below"
    below.mkdir(exist_ok=True)
    relative = f"../{problem_file.name}:build"
    argv = ["train", relative, "--out", str(cut), "--iterations", "60", *SETTINGS, "--no-eval"]
    process = subprocess.Popen([*_stso(), *argv], cwd=below, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        if RunDirectory(cut).has_checkpoint():
            break
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=30)
    if process.returncode != -signal.SIGKILL:
        assert process.returncode == 0, f"the run failed (exit {process.returncode})"
        pytest.skip("the run ended before it could be killed")  # never seen: 60 iterations
    config = json.loads((cut / "config.json").read_text())
    assert config["problem"] == relative
    assert config["problem_source"] == f"{problem_file.resolve()}:build"
    assert config["problem_config"]["eps"] == 0.02
    resumed = subprocess.run(
        [*_stso(), "train", "--resume", str(cut), "--quiet"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stderr
    assert "completed 60 iterations" in resumed.stdout
    a, b = stso.load_run(straight), stso.load_run(cut)
    assert a.checkpoint == b.checkpoint == 60
    _designs_equal(a.design, b.design)
    _designs_equal(a.state.opt_state, b.state.opt_state)
    assert {k: v for k, v in a.history.items() if k != "seconds"} == {
        k: v for k, v in b.history.items() if k != "seconds"
    }

    # stso eval prints the ratio and leaves the training's summary as it was
    summary_before = (cut / "summary.json").read_bytes()
    done = subprocess.run(
        [*_stso(), "eval", str(cut), "--rollouts", "16", "--seed", "3", "--quiet"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert "ratio" in done.stdout
    assert (cut / "summary.json").read_bytes() == summary_before
    evaluation = json.loads((cut / "eval-seed3-r16.json").read_text())
    assert 0 < evaluation["state_cost_ratio"] < 1.5

    # stso plot draws the figures
    done = subprocess.run(
        [*_stso(), "plot", str(cut)], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    for name in ("spacetime.png", "final_snapshot.png", "convergence.png", "actuators.png"):
        assert (cut / "figures" / name).read_bytes()[:4] == b"\x89PNG", name


def _problem_object(problem_file):
    spec = importlib.util.spec_from_file_location("ac_object_module", problem_file)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module.build(module.AllenCahnConfig())


@pytest.mark.slow
def test_a_problem_object_gives_a_complete_run_python_can_resume(problem_file, tmp_path, capsys):
    problem = _problem_object(problem_file)
    out = tmp_path / "object"
    options = dict(rollouts=8, devices=1, eval_rollouts=16, checkpoint_every=4, progress=False)

    def stop_after_5(iteration, row, state):
        if iteration == 5:
            raise KeyboardInterrupt

    first = stso.train(problem, out=out, iterations=10, callback=stop_after_5, **options)
    assert first.status == "interrupted" and first.iterations == 6
    config = json.loads((out / "config.json").read_text())
    assert config["problem"] is None and config["fingerprint"]["name"] == "allen_cahn"
    # a resume takes its config.json, not a config it would silently drop
    with pytest.raises(ValueError, match="uses its own config.json; pass overrides only"):
        stso.train(problem, stso.TrainConfig(iterations=50), out=out, resume=True)
    result = stso.train(problem, out=out, resume=True, iterations=10, progress=False)
    assert result.status == "completed" and result.iterations == 10
    straight = stso.train(problem, out=tmp_path / "straight", iterations=10, **options)
    _designs_equal(result.design, straight.design)
    for name in ("config.json", "metrics.csv", "summary.json", "evaluation.npz"):
        assert (out / name).is_file(), name
    assert result.summary["state_cost_ratio"] == straight.summary["state_cost_ratio"]

    summary = stso.evaluate_run(out, problem=problem, rollouts=16, eval_seed=1)
    assert np.isfinite(summary["state_cost_ratio"]) and summary["eval_seed"] == 1
    assert summary["path"].endswith("eval-seed1-r16.json")
    figures = stso.plot_run(out, problem=problem)
    assert {p.name for p in figures} >= {"spacetime.png", "convergence.png"}
    # the command line cannot rebuild an object: one line naming the fix
    for argv in (["eval", str(out)], ["plot", str(out)], ["train", "--resume", str(out)]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "Problem object" in err[0] and "file.py:build" in err[0]


@pytest.mark.slow
def test_a_problem_object_that_behaves_otherwise_is_not_resumed_or_evaluated(
    problem_file, tmp_path
):
    """A notebook cell re-run with another coefficient before a resume: the run's probe of the
    object it was trained on (config.json) tells the two apart, as for an edited file."""
    spec = importlib.util.spec_from_file_location("ac_probe_module", problem_file)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "object"
    options = dict(rollouts=4, devices=1, eval_rollouts=4, plot=False, progress=False)
    stso.train(module.build(module.AllenCahnConfig()), out=out, iterations=2, **options)
    assert "behaviour" in json.loads((out / "config.json").read_text())["fingerprint"]
    for field in ({"kappa": 50.0}, {"eps": 0.02}):
        other = module.build(module.AllenCahnConfig(**field))
        with pytest.raises(ValueError, match="cannot resume this run: the Problem given now"):
            stso.train(other, out=out, resume=True, iterations=3, progress=False)
    with pytest.raises(ValueError, match="cannot evaluate this run: the Problem given now"):
        stso.evaluate_run(out, problem=other, rollouts=4)
    with pytest.warns(UserWarning, match="loaded with the Problem given now"):
        stso.load_run(out, problem=other)
    same = module.build(module.AllenCahnConfig())  # another object of the same problem
    resumed = stso.train(same, out=out, resume=True, iterations=3, **options)
    assert resumed.status == "completed" and resumed.iterations == 3
    # common noise: each run's object is passed, and checked as eval checks it
    with pytest.raises(ValueError, match=r"compare_runs\(dirs, rollouts=R, problems="):
        stso.compare_runs([out, out], rollouts=4)
    with pytest.raises(ValueError, match="problems is used with rollouts=R"):
        stso.compare_runs([out, out], problems=[same, same])
    with pytest.raises(ValueError, match="cannot compare this run: the Problem given now"):
        stso.compare_runs([out, out], rollouts=4, problems=[other, other])
    comparison = stso.compare_runs([out, out], rollouts=4, problems=[same, same])
    assert comparison["runs"][1]["relative_to_first"] == 0.0


def test_a_registered_file_imported_by_name_and_by_path_is_one_problem(
    problem_file, tmp_path, monkeypatch
):
    """``import lab`` in a script, then ``build("lab.py:build")``: two module objects of one
    file register one factory (it raised 'already registered'); another file's is refused."""
    source = problem_file.read_text().replace(
        "def build(", '@stso.register_problem("twice_imported_test")\ndef build('
    )
    path = tmp_path / "twice_lab.py"
    path.write_text(source)
    _imported("twice_lab", path, monkeypatch)
    assert stso.problems.build(f"{path}:build").name == "allen_cahn"
    other = tmp_path / "other_lab.py"
    other.write_text(source)
    with pytest.raises(
        ValueError,
        match=r"'twice_imported_test' is already registered \(by .*twice_lab\.py:build\)",
    ):
        stso.problems.build(f"{other}:build")


@pytest.mark.slow
def test_a_registered_factory_runs_by_name(problem_file, tmp_path):
    source = problem_file.read_text().replace(
        "def build(",
        '@stso.register_problem("allen_cahn_test", train_defaults={"rollouts": 8})\ndef build(',
    )
    path = tmp_path / "registered_ac.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("registered_ac", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    assert "allen_cahn_test" in stso.problems.names()
    out = tmp_path / "run"
    result = stso.train(
        "allen_cahn_test", out=out, iterations=3, devices=1, eval_rollouts=16, progress=False
    )
    assert result.status == "completed"
    config = json.loads((out / "config.json").read_text())
    assert config["problem"] == "allen_cahn_test"
    assert config["problem_source"] == f"{path.resolve()}:build"
    assert config["train_config"]["rollouts"] == 8
    run = stso.load_run(out)
    assert run.config.problem_config == module.AllenCahnConfig()
    np.testing.assert_allclose(
        stso.evaluate_run(out, rollouts=16)["state_cost_ratio"],
        result.summary["state_cost_ratio"],
        rtol=1e-6,
    )


def test_show_lists_every_field_with_its_default(problem_file, capsys):
    assert cli.main(["show", "heat1d"]) == 0
    out = capsys.readouterr().out
    assert "kappa" in out and "float = 1000.0" in out.split("kappa", 1)[1].splitlines()[0]
    assert "optimizer.b2" in out and "iterations" in out
    assert cli.main(["show", f"{problem_file}:build"]) == 0
    out = capsys.readouterr().out
    assert "eps" in out and "diffusivity" in out and "float = 0.01" in out


def test_show_takes_a_problem_config_without_fields(tmp_path, capsys):
    path = tmp_path / "bare.py"
    path.write_text(
        "import dataclasses\n\n\n@dataclasses.dataclass(frozen=True)\nclass BareConfig:\n"
        "    pass\n\n\ndef build(config: BareConfig):\n    raise AssertionError\n"
    )
    assert cli.main(["show", f"{path}:build"]) == 0
    out = capsys.readouterr().out
    assert "problem fields (BareConfig):\n  (none)" in out and "iterations" in out
    assert out.splitlines()[0] == f"{path}:build"  # no docstring: the name, no empty ': '


def test_help_list_and_show_do_not_start_jax(problem_file):
    script = (
        "import sys; from stso_jax import cli\n"
        "for argv in (['list'], ['show', 'heat1d'], ['show', 'softlimb2d']):\n"
        "    assert cli.main(argv) == 0\n"
        "try:\n"
        "    cli.main(['train', '--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "assert 'jax' not in sys.modules, 'jax was imported'\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(Path(stso.__file__).parent.parent)},
    )
    assert done.returncode == 0, done.stderr
    assert "--estimator {direct,pathwise,likelihood_ratio,naive}" in done.stdout


BROKEN = {
    "syntax.py": (
        "def build(config:\n",
        r"importing problem file .*syntax\.py failed: "
        r"SyntaxError: .* \(.*syntax\.py, line 1\)",
    ),
    "field_order.py": (
        "import dataclasses\n@dataclasses.dataclass(frozen=True)\nclass C:\n    n: int = 8\n"
        "    m: int\ndef build(config: C):\n    pass\n",
        r"importing problem file .*field_order\.py failed: TypeError: non-default argument",
    ),
    "raises.py": (
        "import dataclasses\n@dataclasses.dataclass(frozen=True)\nclass C:\n    n: int = 8\n"
        "def build(config: C):\n    return undefined_name\n",
        r"building problem 'raises\.py:build' failed: NameError: name 'undefined_name' is not "
        r"defined \(.*raises\.py, line 6, in build\)",
    ),
    "cost_channel.py": (
        "import dataclasses\nimport stso_jax as stso\n@dataclasses.dataclass(frozen=True)\n"
        "class C:\n    n: int = 8\ndef build(config: C):\n    grid = stso.Grid1D(8, 1.0)\n"
        "    stso.region_tracking_cost(grid, [((0.2, 0.5), 1.0)], kappa=1.0, n_channels=2,\n"
        "                              channel=2)\n",
        r"channel must be an integer in \[0, 1\], got 2 \(.*cost_channel\.py, line \d+, in build\)",
    ),
    "returns_int.py": (
        "import dataclasses\n@dataclasses.dataclass(frozen=True)\nclass C:\n    n: int = 8\n"
        "def build(config: C):\n    return 5\n",
        r"returns_int\.py:build must return a stso_jax\.Problem, got int",
    ),
}


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_a_problem_file_that_fails_is_one_line_naming_its_line_and_writes_nothing(
    name, tmp_path, monkeypatch, capsys
):
    text, expected = BROKEN[name]
    (tmp_path / name).write_text(text)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "run"
    argv = ["train", f"{name}:build", "--out", str(out), "--devices", "1", "--quiet"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(expected, err[0]), err
    assert not out.exists()


def _imported(name: str, path, monkeypatch):
    """``path`` imported as module ``name``, as ``import name`` would."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, module)
    spec.loader.exec_module(module)
    return module


def test_a_config_of_another_import_of_the_problem_file_is_taken(problem_file, monkeypatch):
    # `import my_ac` in a script and "my_ac.py:build" through the library are two imports of
    # one file, with two classes of one config
    from stso_jax.training.run import _run_config

    module = _imported("my_ac_imported_by_a_script", problem_file, monkeypatch)
    reference = f"{problem_file}:build"
    run_config, _ = _run_config(reference, None, module.AllenCahnConfig(eps=0.03), None, False, {})
    assert isinstance(run_config.problem_config, run_config.entry.config_type)
    assert run_config.problem_config.eps == 0.03
    wanted = r"problem_config must be a AllenCahnConfig \(of .*my_ac\.py\), got a "
    with pytest.raises(ValueError, match=wanted + "TrainConfig"):
        _run_config(reference, None, stso.TrainConfig(), None, False, {})
    # a class of the same name and fields in another file is another config
    elsewhere = problem_file.parent / "elsewhere" / "my_ac.py"
    elsewhere.parent.mkdir(exist_ok=True)
    elsewhere.write_text(PROBLEM_FILE)
    other = _imported("my_ac_of_elsewhere", elsewhere, monkeypatch)
    with pytest.raises(ValueError, match=wanted + r"AllenCahnConfig \(of .*elsewhere"):
        _run_config(reference, None, other.AllenCahnConfig(), None, False, {})


def test_a_problem_file_imports_a_module_beside_it_from_anywhere(tmp_path, monkeypatch, capsys):
    """As when Python runs a script: the file's folder is on the path while it is imported."""
    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "lab_constants_x.py").write_text("EPS = 0.0123\n")
    problem_file = PROBLEM_FILE.replace(
        "import stso_jax as stso", "import stso_jax as stso\nfrom lab_constants_x import EPS"
    )
    assert "from lab_constants_x import EPS" in problem_file
    (lab / "lab_with_sibling.py").write_text(problem_file)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    monkeypatch.delitem(sys.modules, "lab_constants_x", raising=False)
    assert cli.main(["show", "lab/lab_with_sibling.py:build"]) == 0
    assert sys.modules["lab_constants_x"].EPS == 0.0123
    assert str(lab) in sys.path


def test_a_module_in_the_working_directory_is_found_by_its_name(tmp_path, monkeypatch, capsys):
    (tmp_path / "lab_problem.py").write_text(PROBLEM_FILE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    assert cli.main(["show", "lab_problem:build"]) == 0
    assert "eps" in capsys.readouterr().out
    assert cli.main(["show", "no_such_module:build"]) == 2
    assert "no_such_module.py does not exist" in capsys.readouterr().err
    assert cli.main(["show", "lab_problem.py"]) == 2  # the factory's name left out
    assert "'lab_problem.py:build'" in capsys.readouterr().err


@pytest.mark.slow
def test_an_edit_of_the_problem_file_that_changes_the_problem_is_refused(tmp_path):
    from stso_jax.training.behaviour import behaviour
    from stso_jax.training.fingerprint import check_fingerprint, fingerprint
    from stso_jax.training.run_config import RunConfig

    path = tmp_path / "lab.py"
    # the policy's output starts at zero (as the zoo's do): the probe must still see the gain
    path.write_text(PROBLEM_FILE.replace("hidden=(8,)", "hidden=(8,), zero_init_output=True"))
    assert "zero_init_output=True" in path.read_text()
    original = path.read_text()
    run_config = RunConfig.default(f"{path}:build")

    def now():
        problem = run_config.entry.build(run_config.problem_config)
        return problem, fingerprint(problem, run_config.problem_source)

    problem, stamp = now()
    assert stamp["source_file"] == str(path.resolve()) and len(stamp["source_sha256"]) == 64
    started = {**stamp, "behaviour": behaviour(problem)}
    probe = started["behaviour"]
    assert probe["state_cost"] > 0 and probe["force_energy"] > 0 and probe["policy_output"] == 0
    stored = dataclasses.replace(run_config, fingerprint=started)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_fingerprint(stored, stamp, "resume", problem) == started
    # an edit that leaves the problem as it was: taken, said, and both digests kept
    path.write_text(original + "\n# an edit\n")
    problem, stamp = now()
    with pytest.warns(UserWarning, match="behaves as before in the probe .*keeps both digests"):
        kept = check_fingerprint(stored, stamp, "resume", problem)
    assert kept == {
        **started,
        "source_sha256": stamp["source_sha256"],
        "source_sha256_earlier": [started["source_sha256"]],
    }

    # another cost target, actuator width or gain, a forcing that starts after the first
    # probe steps (t <= 0.2), a term acting only on states larger than they reach (|u| <= 1.9):
    # refused, naming what moved
    for old, new, moved in (
        ("((0.3, 0.7), 0.8)", "((0.3, 0.7), 0.6)", "state cost"),
        ("width=0.1", "width=0.15", "force energy"),
        ("gain=5.0", "gain=50.0", "force energy"),
        ("-(x**3)", "-(x**3) + jnp.where(t > 0.25, 0.3, 0.0)", "energy one step on at later"),
        ("-(x**3)", "-(x**3) - jnp.where(jnp.abs(x) > 3.0, x, 0.0)", "energy one step on"),
    ):
        assert old in original
        path.write_text(original.replace(old, new))
        problem, stamp = now()
        with pytest.raises(
            ValueError,
            match=f"cannot resume this run: .*new run. What moved in the probe: .*{moved}",
        ):
            check_fingerprint(stored, stamp, "resume", problem)
        if old != "((0.3, 0.7), 0.8)":  # each check probes (a compile): the rest once
            continue
        for what in ("evaluate", "plot"):
            with pytest.raises(ValueError, match=f"cannot {what} this run: .*behaves differently"):
                check_fingerprint(stored, stamp, what, problem)
        with pytest.warns(UserWarning, match=f"behaves differently; .*probe: .*{moved}"):
            assert check_fingerprint(stored, stamp, "load", problem) == started
        # a probe of another library version may differ for the library's reasons: a warning
        of_another = dataclasses.replace(
            run_config, fingerprint={**started, "behaviour": {**probe, "library": "0.0.1"}}
        )
        with pytest.warns(UserWarning, match="its probe moved, .*across library versions"):
            check_fingerprint(of_another, stamp, "resume", problem)

    # a run stored before behaviour was recorded: a warning, as then
    with pytest.warns(UserWarning, match=r"lab\.py changed since the run last checked it"):
        check_fingerprint(
            dataclasses.replace(run_config, fingerprint=stamp | {"source_sha256": "0" * 64}),
            stamp,
            "evaluate",
            problem,
        )
    other = {**stamp, "n_steps": stamp["n_steps"] + 1}
    with pytest.raises(ValueError, match="differs from the one it was trained with .*n_steps"):
        check_fingerprint(stored, other, "resume", problem)


def test_a_module_edited_after_it_was_imported_is_warned_about_not_probed(tmp_path, monkeypatch):
    # a notebook imported lab_module, then its file was edited: this process still builds the
    # old problem, so probing it says nothing about the file; nothing new is recorded
    from stso_jax.training.behaviour import behaviour
    from stso_jax.training.fingerprint import check_fingerprint, fingerprint
    from stso_jax.training.run_config import RunConfig

    module = tmp_path / "lab_module.py"
    module.write_text(PROBLEM_FILE)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "lab_module", raising=False)
    run_config = RunConfig.default("lab_module:build")
    problem = run_config.entry.build(run_config.problem_config)
    stamp = fingerprint(problem, run_config.problem_source)
    stored = dataclasses.replace(run_config, fingerprint={**stamp, "behaviour": behaviour(problem)})
    module.write_text(PROBLEM_FILE.replace("((0.3, 0.7), 0.8)", "((0.3, 0.7), 0.2)"))
    problem = run_config.entry.build(run_config.problem_config)  # the module imported before
    stamp = fingerprint(problem, run_config.problem_source)
    with pytest.warns(UserWarning, match="from code imported before the edit"):
        kept = check_fingerprint(stored, stamp, "resume", problem)
    assert kept == stored.fingerprint  # the old digest: a fresh process probes the file again
    monkeypatch.delitem(sys.modules, "lab_module")


def test_an_installed_package_names_its_problems_by_entry_point(tmp_path, monkeypatch, capsys):
    import importlib.metadata

    from stso_jax.problems import registry

    (tmp_path / "lab_plugin.py").write_text(PROBLEM_FILE)
    monkeypatch.syspath_prepend(str(tmp_path))
    group = registry.ENTRY_POINT_GROUP
    points = importlib.metadata.EntryPoints(
        [
            importlib.metadata.EntryPoint("lab_ac", "lab_plugin:build", group),
            importlib.metadata.EntryPoint("lab_broken", "no_such_lab_module:build", group),
        ]
    )

    def entry_points(group=None, name=None):
        return points.select(group=group, **({} if name is None else {"name": name}))

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    assert cli.main(["show", "lab_ac"]) == 0
    assert "eps" in capsys.readouterr().out
    assert registry.resolve("lab_ac").source == "lab_plugin:build"
    with pytest.warns(UserWarning, match="'lab_broken' .*cannot import module"):
        listed = registry.names()
    assert "lab_ac" in listed and "heat1d" in listed and "lab_broken" not in listed


def _ring_strip_problem():
    """Allen-Cahn on an 8 x 6 strip, periodic in x and fixed at 0 in y (a boundary per
    axis), under coloured noise, with 2 actuators and a box to hold at 0.5."""
    grid = stso.Grid2D(8, 6, 1.0, 0.75, ("periodic", "dirichlet"))
    spde = stso.SemilinearSPDE(
        grid,
        0.02,
        linear=lambda x: 0.01 * stso.laplacian(x[0], grid)[None] + x,
        nonlinear=lambda t, x: -(x**3),
        initial_state=lambda key: jnp.zeros((1, 8, 6)),
    )
    spde = spde.with_noise_covariance(stso.SpectralCovariance.power_law(grid, 1.0))
    actuation = stso.GaussianActuation(grid, 2, gain=5.0, width=0.15)
    cost = stso.region_tracking_cost(grid, [(((0.3, 0.7), (0.2, 0.5)), 0.5)], kappa=10.0)
    policy = stso.MLP(2, hidden=(8,))
    return stso.Problem(spde, actuation, policy, cost, horizon=0.1, rho=4.0, name="strip")


@pytest.mark.slow
def test_a_2d_problem_with_a_boundary_per_axis_resumes_loads_and_plots_its_field(tmp_path):
    problem = _ring_strip_problem()
    out = tmp_path / "strip"
    options = dict(rollouts=4, devices=1, eval_rollouts=8, checkpoint_every=2, progress=False)
    first = stso.train(problem, out=out, iterations=2, plot=False, **options)
    assert first.status == "completed"
    assert json.loads((out / "config.json").read_text())["fingerprint"]["grid"]["boundary"] == [
        "periodic",
        "dirichlet",
    ]
    # the stored fingerprint (JSON: a list) is the one the problem gives now (a tuple)
    result = stso.train(problem, out=out, resume=True, iterations=4, progress=False, plot=False)
    assert result.status == "completed" and result.iterations == 4
    assert stso.load_run(out, problem=problem).checkpoint == 4
    assert np.isfinite(stso.evaluate_run(out, problem=problem, rollouts=4)["state_cost_ratio"])
    figures = {p.name for p in stso.plot_run(out, problem=problem)}
    assert figures == {"field_snapshots.png", "convergence.png", "actuators.png"}


def test_the_fingerprint_is_what_config_json_gives_back():
    from stso_jax.training.fingerprint import fingerprint

    grid = stso.Grid2D(np.int64(6), 4, 1.0, 0.5, ("periodic", "neumann"))  # NumPy sizes too
    spde = stso.HeatEquation(grid, 0.05)
    actuation = stso.GaussianActuation(grid, 1, width=0.2)
    cost = stso.region_tracking_cost(grid, [(((0.2, 0.6), (0.1, 0.3)), 1.0)], kappa=1.0)
    problem = stso.Problem(spde, actuation, stso.MLP(1, hidden=(2,)), cost, horizon=0.1, rho=1.0)
    stamp = fingerprint(problem)
    assert json.loads(json.dumps(stamp)) == stamp
    assert stamp["grid"]["boundary"] == ["periodic", "neumann"]


def test_a_moved_problem_file_says_how_to_point_the_run_at_it(tmp_path, monkeypatch):
    from stso_jax.training.run_config import RunConfig

    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "lab_moved.py").write_text(PROBLEM_FILE)
    monkeypatch.chdir(lab)
    RunConfig.default("lab_moved.py:build").save(tmp_path / "config.json")
    moved = tmp_path / "elsewhere"
    moved.mkdir()
    (lab / "lab_moved.py").rename(moved / "lab_moved.py")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=r"lab_moved\.py does not exist .*set \"problem_source\""):
        RunConfig.load(tmp_path / "config.json")
    # a file of that name here is tried, and its own error kept
    (tmp_path / "lab_moved.py").write_text("x = 1\n")
    with pytest.raises(ValueError, match="has no attribute 'build'"):
        RunConfig.load(tmp_path / "config.json")
    (tmp_path / "lab_moved.py").unlink()
    stored = json.loads((tmp_path / "config.json").read_text())
    stored["problem_source"] = f"{moved / 'lab_moved.py'}:build"
    (tmp_path / "config.json").write_text(json.dumps(stored))
    run_config = RunConfig.load(tmp_path / "config.json")
    assert run_config.entry.build(run_config.problem_config).name == "allen_cahn"


@pytest.mark.slow
def test_a_config_json_trains_again_from_another_directory(tmp_path, monkeypatch):
    """``stso train --config DIR/config.json`` reproduces a run of a problem file from
    wherever it is typed, as --resume, eval and plot do (it looked for the file's relative
    name in the working directory)."""
    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "lab_again.py").write_text(PROBLEM_FILE)
    monkeypatch.chdir(lab)
    tiny = ["--iterations", "1", "--rollouts", "2", "--devices", "1", "--no-eval", "--quiet"]
    assert cli.main(["train", "lab_again.py:build", "--out", "first", *tiny]) == 0
    monkeypatch.chdir(tmp_path)
    stored = lab / "first" / "config.json"
    assert cli.main(["train", "--config", str(stored), "--out", "again", *tiny]) == 0
    again = json.loads((tmp_path / "again" / "config.json").read_text())
    first = json.loads(stored.read_text())
    assert again["problem"] == first["problem"] == "lab_again.py:build"
    assert again["problem_source"] == first["problem_source"]
    assert again["fingerprint"]["source_sha256"] == first["fingerprint"]["source_sha256"]


def test_a_config_field_removed_from_the_problem_file_names_the_value_the_run_had(
    tmp_path, monkeypatch
):
    from stso_jax.training.run_config import RunConfig

    path = tmp_path / "lab_field.py"
    monkeypatch.chdir(tmp_path)
    path.write_text(PROBLEM_FILE.replace("    kappa: float = 100.0\n", "    kappa: float = 70.0\n"))
    RunConfig.default("lab_field.py:build").save(tmp_path / "config.json")
    path.write_text(
        PROBLEM_FILE.replace("    kappa: float = 100.0\n", "").replace(
            "kappa=config.kappa", "kappa=70.0"
        )
    )
    with pytest.raises(ValueError, match=r"trained with kappa=70\.0, which AllenCahnConfig no"):
        RunConfig.load(tmp_path / "config.json")


@pytest.mark.slow
def test_a_probe_number_that_is_not_finite_in_both_probes_hides_no_change():
    """The probe's farther state is an extrapolation: for a concentration decaying under
    ``sqrt(c)`` it is negative and its numbers are NaN, in the probe of the run and in that of
    the edited file alike. They agree; a number finite in both that moved is still a sure
    change (another cost target), while an overflow in only one probe leaves it unsure."""
    from stso_jax.training.behaviour import behaviour, behaviour_change

    grid = stso.Grid1D(8, 1.0, "neumann")

    def problem(target):
        spde = stso.SemilinearSPDE(
            grid,
            0.05,
            linear=lambda x: -10.0 * x,
            nonlinear=lambda t, x: 0.1 * jnp.sqrt(x),
            initial_state=lambda key: jnp.ones((1, 8)),
        )
        actuation = stso.GaussianActuation(grid, 1, gain=0.1, width=0.2)
        cost = stso.region_tracking_cost(grid, [((0.0, 1.0), target)], kappa=1.0)
        return stso.Problem(spde, actuation, stso.MLP(1, hidden=(4,)), cost, horizon=0.5, rho=1e4)

    then, now = behaviour(problem(0.8)), behaviour(problem(0.5))
    assert then["far_step_energy"] is None and then["later_step_energy"] is not None
    moved, sure = behaviour_change(then, now)
    assert sure and "the state cost of 5 probe steps" in moved
    assert "energy one step on from a farther state" not in moved  # NaN in both: agrees
    assert behaviour_change(then, behaviour(problem(0.8))) == ("", True)
    overflowed = {**then, "state_cost": None}
    assert behaviour_change(then, overflowed)[1] is False  # finite in one probe only
    assert behaviour_change(then, {**now, "library": "0.0.1"})[1] is False


@pytest.mark.slow
def test_the_probe_sees_what_a_policy_reads_when_its_initial_output_is_zero_whatever_it_reads():
    """A sensor feedback whose gains start at zero outputs 0 at every state: the initial
    policy's numbers cannot tell which nodes it reads. The probe's policy with moved weights
    can: reading other sensors is a sure change, the same sensors none."""
    import flax.linen as nn

    from stso_jax.training.behaviour import behaviour, behaviour_change

    class Sensors(nn.Module):
        nodes: tuple[int, ...]
        saturation: float | None = None  # log(saturation - x): NaN at the probe's far state

        @nn.compact
        def __call__(self, x, t=0.0):
            readings = x[0][jnp.asarray(self.nodes)]
            if self.saturation is not None:
                readings = jnp.log(self.saturation - readings)
            return nn.Dense(2, kernel_init=nn.initializers.zeros)(readings)

    grid = stso.Grid1D(16, 1.0, "dirichlet")
    spde = stso.HeatEquation(grid, 0.01, diffusivity=0.05)
    actuation = stso.GaussianActuation(grid, 2, gain=5.0, width=0.1)
    cost = stso.region_tracking_cost(grid, [((0.3, 0.7), 1.0)], kappa=10.0)

    def probe(nodes, saturation=None):
        policy = Sensors(nodes, saturation)
        return behaviour(stso.Problem(spde, actuation, policy, cost, horizon=0.2, rho=10.0))

    for saturation in (None, 0.5):  # 0.5: the far state's numbers are not finite, kept apart
        then, now = probe((3, 8, 12), saturation), probe((2, 9, 13), saturation)
        assert then["later_policy_output"] == now["later_policy_output"] == 0.0
        moved, sure = behaviour_change(then, now)
        assert sure and moved.startswith("the output of a policy with moved weights")
        assert behaviour_change(then, probe((3, 8, 12), saturation)) == ("", True)
    assert then["far_moved_policy_output"] is None


@pytest.mark.slow
def test_hooks_cannot_replace_the_run_s_own_summary_and_a_failing_plot_hook_says_what_is_kept(
    problem_file, tmp_path, capsys, monkeypatch
):
    """A metrics hook's names the summary already gives (the ratio, the status) are left out
    with a warning, its own kept; a plot hook that raises after training exits 70 with a last
    line saying the run is trained, evaluated and summarised and how to draw the figures."""
    from stso_jax.evaluation import Evaluation
    from stso_jax.training.summary import RUN_FACTS

    source = problem_file.read_text().replace(
        "def build(",
        "def _metrics(problem, evaluation):\n"
        "    return {'state_cost_ratio': 123.0, 'status': 'mine', 'my_metric': 1.5}\n\n\n"
        "def _plot(problem, evaluation, figures):\n"
        "    raise RuntimeError('the hook is broken')\n\n\n"
        '@stso.register_problem("hooked_test", metrics=_metrics, plot=_plot)\ndef build(',
    )
    path = tmp_path / "hooked_ac.py"
    path.write_text(source)
    _imported("hooked_ac", path, monkeypatch)
    out = tmp_path / "run"
    argv = ["train", "hooked_test", "--out", str(out), "--iterations", "2", *SETTINGS]
    assert cli.main(argv) == 70
    err = capsys.readouterr().err
    assert "returned 'state_cost_ratio', 'status', which summary.json gives" in err
    last = err.strip().splitlines()[-1]
    assert "RuntimeError: the hook is broken" in last
    assert (
        f"the run is trained and evaluated and its summary written; after a fix, stso plot {out}"
        in last
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["my_metric"] == 1.5
    assert summary["state_cost_ratio"] == pytest.approx(
        Evaluation.load(out / "evaluation.npz").ratio
    )
    # every other name summary.json holds is one a hook cannot take
    library = {"eval_seed", *Evaluation.load(out / "evaluation.npz").summary()}
    assert set(summary) - {"my_metric"} - library <= RUN_FACTS
