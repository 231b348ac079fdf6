"""The user docs cannot rot: the tutorial runs as written, the API reference builds from the
docstrings without warnings and lists every public name, and the README and docs point only
inside the repository."""

import os
import re
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import pytest

import stso_jax as stso

ROOT = Path(__file__).resolve().parent.parent
FENCE = re.compile(r"^```(\w+)\n(.*?)^```$", re.S | re.M)


def tutorial_script(markdown: str) -> tuple[dict[str, str], str]:
    """``({file name: text}, driver script)`` from a page: python blocks whose first line is
    ``# file: NAME`` are files, the other python blocks run in order, bash blocks run as
    commands between them."""
    files, parts = {}, ["import subprocess\n"]
    for language, body in FENCE.findall(markdown):
        first = body.splitlines()[0] if body.strip() else ""
        if language == "python" and first.startswith("# file: "):
            files[first.removeprefix("# file: ").strip()] = body
        elif language == "python":
            parts.append(body)
        elif language == "bash":
            for command in body.strip().splitlines():
                parts.append(f"subprocess.run({command!r}, shell=True, check=True)\n")
    return files, "\n".join(parts)


def test_the_tutorial_blocks_are_found():
    files, script = tutorial_script((ROOT / "docs" / "tutorial.md").read_text())
    assert list(files) == ["allen_cahn.py", "fitzhugh_nagumo.py", "strip.py"]
    assert "stso.train(" in script and "stso eval runs/ac" in script


@pytest.mark.slow
def test_the_tutorial_runs_as_written(tmp_path):
    """Trains Allen-Cahn for 150 iterations, evaluates and plots: about a minute."""
    files, script = tutorial_script((ROOT / "docs" / "tutorial.md").read_text())
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    (tmp_path / "tutorial.py").write_text(script)
    bin_dir = str(Path(sys.executable).parent)
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"}
    done = subprocess.run(
        [sys.executable, "tutorial.py"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stderr[-4000:] + done.stdout[-2000:]
    for name in ("spacetime.png", "final_snapshot.png", "convergence.png", "actuators.png"):
        assert (tmp_path / "runs" / "ac" / "figures" / name).is_file()
    assert (tmp_path / "runs" / "ac" / "eval-seed1.json").is_file()


@pytest.mark.slow
def test_the_extension_page_runs_as_written_but_for_its_trainings(tmp_path):
    """Its Python blocks run in order and its problem file builds and registers; its commands
    (train, resume, eval, plot, compare of that file) are the CLI's own, tested elsewhere, and
    would add a minute of training."""
    files, script = tutorial_script((ROOT / "docs" / "extending.md").read_text())
    assert list(files) == ["ramp_heat.py"] and "stso train ramp_heat.py:build" in script
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    lines = [line for line in script.splitlines() if not line.startswith("subprocess.run(")]
    lines += [
        "from stso_jax.problems import registry",
        "built = registry.build('ramp_heat.py:build')",
        "assert built.actuation.n_actuators == 2 and registry.resolve('ramp_heat').plot",
    ]
    (tmp_path / "page.py").write_text("\n".join(lines) + "\n")
    done = subprocess.run(
        [sys.executable, "page.py"], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-4000:]


API_MODULES = ["stso_jax", "stso_jax.training", "stso_jax.problems", "stso_jax.spde"]
API_MODULES += ["stso_jax.plotting"]


@pytest.mark.slow
def test_the_api_reference_builds_without_warnings_and_lists_every_public_name(tmp_path):
    import pdoc

    out = tmp_path / "api"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # pdoc reports what it cannot resolve as warnings
        pdoc.render.configure(docformat="google", show_source=False)
        pdoc.pdoc(*API_MODULES, output_directory=out)
    index = (out / "stso_jax.html").read_text()
    missing = [name for name in stso.__all__ if f'id="{name}"' not in index]
    assert not missing, missing
    command = " ".join(API_MODULES)
    assert command in (ROOT / "docs" / "api.md").read_text()


def test_readme_and_docs_point_inside_the_repository():
    texts = {p: p.read_text() for p in [ROOT / "README.md", *(ROOT / "docs").glob("*.md")]}
    for path, text in texts.items():
        assert "../shared" not in text and "DESIGN.md" not in text, path
        for target in re.findall(r"\]\(([^)#]+)\)", text):
            if target.startswith("http"):
                continue
            assert (path.parent / target).exists(), f"{path.name} links to missing {target}"
    readme = texts[ROOT / "README.md"]
    for word in ("load average", "EPYC", "Xeon"):
        assert word.lower() not in readme.lower(), word


def test_the_readme_commands_are_the_ci_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    command = textwrap.dedent(ci).strip().splitlines()[-1]
    assert command in readme
