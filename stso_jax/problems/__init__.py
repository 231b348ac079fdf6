"""Problems: the paper's experiments and the library's own, registered by name.

Each module here is one problem: a frozen config dataclass (built from the shared pieces of
:mod:`stso_jax.problems.common`) and a factory ``build(config) -> Problem`` registered with
:func:`~stso_jax.problems.registry.register_problem`. Importing this package imports them all,
so a new problem is one new file. The modules reach the engine through the public API
(``stso.HeatEquation``, ...), as a user's own problem file would, and share the input checks
of :mod:`stso_jax._checks` and the pieces of :mod:`~stso_jax.problems.common`; ``stso_jax``
loads the engine on first use, so ``stso list`` and ``stso show`` read the configs without
starting JAX.
"""

import importlib
import pkgutil

from stso_jax.problems.registry import (
    ProblemEntry,
    build,
    get,
    names,
    register_problem,
    resolve,
)

for _module in pkgutil.iter_modules(__path__):
    if _module.name not in ("registry", "common"):
        importlib.import_module(f"{__name__}.{_module.name}")

__all__ = ["ProblemEntry", "build", "get", "names", "register_problem", "resolve"]
