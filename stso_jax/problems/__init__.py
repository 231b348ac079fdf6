"""The paper's experiments as registered problems (one module each, found automatically)."""

import importlib
import pkgutil

from stso_jax.problems.registry import ProblemEntry, build, get, names, register

for _module in pkgutil.iter_modules(__path__):
    if _module.name != "registry":
        importlib.import_module(f"{__name__}.{_module.name}")

__all__ = ["ProblemEntry", "build", "get", "names", "register"]
