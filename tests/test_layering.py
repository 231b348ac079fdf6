"""The package's layers: plotting draws from data and imports nothing above it, and an import
inside a function says why it is there."""

import ast
import gc
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "stso_jax"


@pytest.mark.slow
def test_plotting_imports_no_training_problems_or_config_module():
    script = (
        "import sys, stso_jax.plotting\n"
        "bad = [m for m in sys.modules if m.startswith(('stso_jax.training', 'stso_jax.problems'))"
        " or m == 'stso_jax.config']\n"
        "assert not bad, bad\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def _parsed_package() -> list[tuple[Path, list[str], ast.Module]]:
    """Every module of the package: path, lines and syntax tree, parsed with the garbage
    collector held off: on CPython 3.11 a collection during ``ast.parse`` that runs Python
    finalizers (an earlier test's unretrieved asyncio task logging its exception) raises
    "SystemError: AST constructor recursion depth mismatch"."""
    modules = []
    gc.disable()
    try:
        for path in sorted(PACKAGE.rglob("*.py")):
            lines = path.read_text().splitlines()
            modules.append((path, lines, ast.parse("\n".join(lines))))
    finally:
        gc.enable()
    return modules


def test_every_import_inside_a_function_says_why():
    """An import of the package (or of JAX) in a function body needs a comment on its line or
    the line above (what it avoids at import time)."""
    silent = []
    for path, lines, tree in _parsed_package():
        for node in ast.walk(tree):
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for inner in ast.walk(node):
                if isinstance(inner, ast.ImportFrom):
                    module = inner.module or ""
                elif isinstance(inner, ast.Import):
                    module = inner.names[0].name
                else:
                    continue
                if module.split(".")[0] not in ("stso_jax", "jax"):
                    continue
                nearby = lines[max(0, inner.lineno - 2) : inner.lineno]
                if not any("#" in line for line in nearby):
                    silent.append(f"{path.relative_to(PACKAGE)}:{inner.lineno} {module}")
    assert not silent, silent


def test_the_type_checkers_imports_are_the_exports_and_every_public_module_is_an_attribute():
    """``__init__``'s TYPE_CHECKING block mirrors ``_EXPORTS`` name for name and module for
    module (editors see what ``stso.NAME`` loads), and a fresh process reaches each public
    module as ``stso_jax.MODULE`` without importing it first."""
    init = PACKAGE / "__init__.py"
    tree = ast.parse(init.read_text())
    block = next(
        n for n in tree.body if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test)
    )
    mirrored = {
        a.name: n.module for n in block.body if isinstance(n, ast.ImportFrom) for a in n.names
    }
    exports = ast.literal_eval(
        next(
            n.value
            for n in tree.body
            if isinstance(n, ast.Assign) and n.targets[0].id == "_EXPORTS"
        )
    )
    assert mirrored == exports
    public = sorted(
        p.stem if p.is_file() else p.name
        for p in PACKAGE.iterdir()
        if not p.name.startswith("_") and (p.suffix == ".py" or (p / "__init__.py").exists())
    )
    script = f"import stso_jax\nfor name in {public!r}:\n    getattr(stso_jax, name)\n"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
