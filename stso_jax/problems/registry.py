"""Problems by name or by reference: a frozen config dataclass plus ``build(config) -> Problem``.

A problem is a factory ``build(config: MyConfig) -> Problem`` whose one parameter is annotated
with a frozen dataclass that gives every field a default (the annotation is how ``--set`` and
``stso show`` find the fields). Everywhere a problem is named — ``stso train``, ``stso show``,
:func:`stso_jax.train`, a run's ``config.json`` — it may be

* a registered name (``heat1d``; :func:`register_problem` registers one, and an installed
  package names its problems as entry points of the group ``stso_jax.problems``, e.g.
  ``allen_cahn = "my_lab.problems:build"`` under ``[project.entry-points."stso_jax.problems"]``
  in its ``pyproject.toml``, which makes ``stso train allen_cahn`` work),
* ``module:attr`` (``my_lab.problems:build_ac``, an importable module), or
* ``path/to/file.py:attr`` (a file; it is imported as a module, so code at its top level runs).

``attr`` is the factory (or anything :func:`register_problem` returned). A run directory
records the reference and, for a file, its absolute path, so that ``stso eval``, ``stso plot``
and ``stso train --resume`` find the problem again from a fresh process and another working
directory. This module imports no JAX.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.metadata
import importlib.util
import inspect
import os
import pathlib
import re
import sys
import traceback
import warnings
from collections.abc import Callable, Mapping
from typing import Any

_REGISTRY: dict[str, ProblemEntry] = {}
_ENTRY_ATTRIBUTE = "__stso_problem__"
ENTRY_POINT_GROUP = "stso_jax.problems"  # installed packages' problems, by name


@dataclasses.dataclass(frozen=True)
class ProblemEntry:
    """A problem the library can build, train, evaluate and plot.

    Attributes:
        name: what ``config.json`` records and ``stso list`` prints: the registered name, or
            the reference the problem was found by (``file.py:build``).
        description: one line for ``stso list`` (default: the first sentence of the factory's
            docstring, else of its module's where the module is a file).
        config_type: the frozen dataclass of the problem's parameters.
        build: ``config -> Problem``.
        train_defaults: overrides of :class:`~stso_jax.config.TrainConfig` defaults by field
            name (``{"iterations": 1000, "policy_lr": 5e-4}``).
        plot: optional figures of the problem's own, drawn after the generic ones:
            ``plot(problem, evaluation, figures_dir) -> list[pathlib.Path]`` with the built
            :class:`~stso_jax.problem.Problem`, the held-out
            :class:`~stso_jax.evaluation.Evaluation` and the run's ``figures/`` directory; it
            returns the files it wrote (draw on :func:`stso_jax.plotting.new_figure`).
        metrics: optional task measures added to the run's summary:
            ``metrics(problem, evaluation) -> dict`` of JSON-serialisable values.
        source: where a fresh process imports the problem from: ``module:attr`` or
            ``/absolute/path/file.py:attr``; None for the library's own problems.
    """

    name: str
    description: str
    config_type: type
    build: Callable[[Any], Any]
    train_defaults: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    plot: Callable[..., Any] | None = None
    metrics: Callable[..., dict] | None = None
    source: str | None = None

    def default_config(self):
        """The config dataclass at its defaults."""
        return self.config_type()


def _first_sentence(text: str) -> str:
    """The first sentence of a docstring's first paragraph, on one line (a first line that
    runs on into the next is joined, not cut)."""
    paragraph = text.strip().split("\n\n")[0]
    joined = " ".join(line.strip() for line in paragraph.splitlines())
    return re.split(r"(?<=[.!?])\s+(?=[A-Z])", joined, maxsplit=1)[0]


def register_problem(
    name: str,
    build: Callable | None = None,
    *,
    description: str | None = None,
    train_defaults: Mapping[str, Any] | None = None,
    plot: Callable[..., Any] | None = None,
    metrics: Callable[..., dict] | None = None,
):
    """Register ``build`` as problem ``name``; as a decorator, ``@register_problem("name")``.

    ``build(config: MyConfig) -> Problem`` takes one parameter annotated with a frozen config
    dataclass whose fields all have defaults. ``description`` defaults to the first sentence of
    ``build``'s docstring, else of its module's; ``train_defaults``, ``plot`` and ``metrics``
    are as in :class:`ProblemEntry`. Returns ``build`` (so the decorated function stays
    callable), with its entry attached; registering another factory under a taken name raises
    ``ValueError`` (the same factory of the same file, imported again, replaces its entry).
    """
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"problem name must be a non-empty string without ':', got {name!r}")

    def decorate(factory):
        entry = entry_from_factory(
            factory,
            name=name,
            description=description,
            train_defaults=train_defaults,
            plot=plot,
            metrics=metrics,
            source=_source_of(factory),
        )
        existing = _REGISTRY.get(name)
        # the same factory again (a module imported again, or by name and then by its file's
        # path: two module objects of one file) replaces its entry; another one is refused
        same = _qualified(existing.build) == _qualified(factory) if existing else True
        same = same or (entry.source is not None and existing.source == entry.source)
        if not same:
            by = existing.source or _qualified(existing.build)
            raise ValueError(f"a problem named {name!r} is already registered (by {by})")
        _REGISTRY[name] = entry
        setattr(factory, _ENTRY_ATTRIBUTE, entry)
        return factory

    return decorate if build is None else decorate(build)


def entry_from_factory(
    factory: Callable,
    *,
    name: str,
    description: str | None = None,
    train_defaults: Mapping[str, Any] | None = None,
    plot=None,
    metrics=None,
    source: str | None = None,
) -> ProblemEntry:
    """A :class:`ProblemEntry` for ``factory``, its config type read from the annotation of its
    one parameter; ``ValueError`` naming ``name`` if the factory does not have that form."""
    if not callable(factory):
        raise ValueError(f"problem {name!r} must be a function build(config) -> Problem")
    try:
        parameters = list(inspect.signature(factory).parameters.values())
    except (TypeError, ValueError):
        parameters = []
    if len(parameters) != 1:
        raise ValueError(
            f"problem {name!r}: the factory must take exactly one parameter, the config "
            f"(build(config: MyConfig) -> Problem), got {len(parameters)}"
        )
    config_type = parameters[0].annotation
    if config_type is inspect.Parameter.empty:
        raise ValueError(
            f"problem {name!r}: the factory's parameter {parameters[0].name!r} has no "
            "annotation; annotate it with the config dataclass (build(config: MyConfig) -> "
            "Problem), which is how the library knows the problem's fields"
        )
    if isinstance(config_type, str):
        # only this annotation: evaluating the return annotation (``-> stso.Problem``) would
        # import the engine, and ``stso show`` reads configs without it
        try:
            config_type = eval(config_type, getattr(factory, "__globals__", {}))  # noqa: S307
        except Exception as error:  # a bad annotation in user code: say which
            raise ValueError(
                f"problem {name!r}: cannot read the annotation of the factory's parameter: {error}"
            ) from None
    check_config_type(name, config_type)
    if description is None:  # the factory's docstring, else its module's: the first line
        module = sys.modules.get(getattr(factory, "__module__", None) or "")
        # a module of a file only: a notebook's __main__ has the interpreter's docstring
        of_file = module is not None and getattr(module, "__file__", None) is not None
        text = inspect.getdoc(factory) or (inspect.getdoc(module) if of_file else None) or ""
        description = _first_sentence(text)
    return ProblemEntry(
        name,
        description,
        config_type,
        factory,
        dict(train_defaults or {}),
        plot=plot,
        metrics=metrics,
        source=source,
    )


def check_config_type(name: str, config_type) -> None:
    """``ValueError`` unless ``config_type`` is a frozen dataclass whose fields have defaults."""
    if not (isinstance(config_type, type) and dataclasses.is_dataclass(config_type)):
        raise ValueError(
            f"problem {name!r}: the factory's parameter must be annotated with a config "
            f"dataclass (build(config: MyConfig) -> Problem), got {config_type!r}"
        )
    if not config_type.__dataclass_params__.frozen:
        raise ValueError(
            f"problem {name!r}: config {config_type.__name__} must be a frozen dataclass "
            "(@dataclasses.dataclass(frozen=True))"
        )
    missing = [
        f.name
        for f in dataclasses.fields(config_type)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ValueError(
            f"problem {name!r}: every field of {config_type.__name__} needs a default "
            f"(missing: {', '.join(missing)})"
        )


def resolve(reference, *, source: str | None = None) -> ProblemEntry:
    """The problem ``reference`` names: a registered name, ``module:attr``, ``file.py:attr``,
    a factory function or a :class:`ProblemEntry`.

    ``source`` (what a run directory recorded) is tried first for a file reference, and when a
    name is not registered in this process. Raises ``ValueError`` saying what was tried.
    """
    if isinstance(reference, ProblemEntry):
        return reference
    if callable(reference):
        entry = getattr(reference, _ENTRY_ATTRIBUTE, None)
        if entry is not None:
            return entry
        name = getattr(reference, "__name__", repr(reference))
        return entry_from_factory(reference, name=name, source=_source_of(reference))
    if not isinstance(reference, str) or not reference:
        raise ValueError(f"problem must be a name or a reference 'module:attr', got {reference!r}")
    if ":" not in reference:
        _load_builtin()
        if reference not in _REGISTRY:
            _load_plugin(reference)
        if reference not in _REGISTRY and source is not None:
            _from_reference(source)  # the module that registers it
        if reference in _REGISTRY:
            return _REGISTRY[reference]
        if reference.endswith(".py"):  # a file without the factory's name
            raise ValueError(
                f"problem reference {reference!r} names a file but not its factory: "
                f"'{reference}:build' (or the name of the function that builds the Problem)"
            )
        raise ValueError(
            f"problem must be one of {', '.join(names())}, or a reference 'module:attr' or "
            f"'file.py:attr'; got {reference!r}"
        )
    if source is not None and is_file_reference(source):
        if _file_of(source).is_file():
            return dataclasses.replace(_from_reference(source), name=reference)
        if not (is_file_reference(reference) and not _file_of(reference).is_file()):
            return _from_reference(reference)  # its own errors (a file here without attr)
        file, _, attr = source.rpartition(":")
        raise ValueError(
            f"problem file {file} does not exist (the run's problem {reference!r}): put it "
            'back, or, if it moved, set "problem_source" in the run\'s config.json to '
            f"its new place (/new/path/{pathlib.Path(file).name}:{attr}); the run checks "
            "that the file there builds the problem it was trained on"
        )
    return _from_reference(reference)


def get(name: str) -> ProblemEntry:
    """The registered problem ``name``; ``ValueError`` listing the known names otherwise."""
    _load_builtin()
    if name not in _REGISTRY:
        _load_plugin(name)
    if name not in _REGISTRY:
        raise ValueError(f"problem must be one of {', '.join(names())}; got {name!r}")
    return _REGISTRY[name]


def names() -> list[str]:
    """Registered problem names, sorted: the library's, those registered in this process and
    those installed packages name (:data:`ENTRY_POINT_GROUP`; one that fails to load is
    warned about and left out)."""
    _load_builtin()
    for point in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if point.name not in _REGISTRY:
            try:
                _load_plugin(point.name)
            except ValueError as error:
                warnings.warn(f"problem {point.name!r} ({point.value}): {error}", stacklevel=2)
    return sorted(_REGISTRY)


def _load_plugin(name: str) -> None:
    """Register the problem an installed package names ``name`` in :data:`ENTRY_POINT_GROUP`,
    if one does; its source is the entry point's ``module:attr``."""
    for point in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP, name=name):
        entry = _from_reference(point.value)
        _REGISTRY[name] = dataclasses.replace(entry, name=name, source=point.value)
        return


def build(reference, config=None):
    """Build problem ``reference`` from ``config`` (default: its default config)."""
    entry = resolve(reference)
    return build_entry(entry, config if config is not None else entry.default_config())


def build_entry(entry: ProblemEntry, config):
    """``entry.build(config)``. An exception raised by a problem of one's own (a reference or
    a factory) becomes a ``ValueError`` that names the problem, the exception and the line of
    the user's code it came from (the command line prints it as one line, exit status 2)."""
    if getattr(entry.build, "__module__", "").startswith("stso_jax."):  # the library's own
        return entry.build(config)
    try:
        return entry.build(config)
    except Exception as error:
        raise ValueError(_user_code_failed(f"building problem {entry.name!r}", error)) from error


def _user_code_failed(what: str, error: BaseException) -> str:
    """``"<what> failed: NameError: ... (my_ac.py, line 12, in build)"``: the innermost frame
    of the traceback outside this library and outside Python's own and installed packages."""
    where, text = None, str(error)
    if isinstance(error, SyntaxError) and error.filename:
        where, text = f"{error.filename}, line {error.lineno}", error.msg
    library = pathlib.Path(__file__).resolve().parents[1]
    installed = {pathlib.Path(p).resolve() for p in (sys.prefix, sys.base_prefix)}
    frames = [] if where is not None else reversed(traceback.extract_tb(error.__traceback__))
    for summary in frames:
        if summary.filename.startswith("<"):
            continue
        file = pathlib.Path(summary.filename).resolve()
        if not file.is_relative_to(library) and not any(file.is_relative_to(p) for p in installed):
            where = f"{summary.filename}, line {summary.lineno}, in {summary.name}"
            break
    text = " ".join(text.split()) or "(no message)"
    return f"{what} failed: {type(error).__name__}: {text}" + (f" ({where})" if where else "")


# -- references -------------------------------------------------------------------------------


def _from_reference(reference: str) -> ProblemEntry:
    target, _, attr = reference.rpartition(":")
    if not target or not attr.isidentifier():
        raise ValueError(
            f"problem reference must be 'module:attr' or 'path/file.py:attr', got {reference!r}"
        )
    if is_file_reference(reference):
        path = _file_of(reference)
        if not path.is_file():
            raise ValueError(f"problem file {target} does not exist (reference {reference!r})")
        module = _import_file(path)
        source = f"{path.resolve()}:{attr}"
    else:
        module, source = _import_module(target), reference
        if module is None:  # not importable from sys.path: a module in the working directory
            path = pathlib.Path(*target.split(".")).with_suffix(".py").resolve()
            if not path.is_file():
                raise ValueError(
                    f"cannot import module {target!r} of problem {reference!r}: it is not on "
                    f"Python's path and {path} does not exist"
                )
            module, source = _import_file(path), f"{path.resolve()}:{attr}"
    if not hasattr(module, attr):
        raise ValueError(f"{target} has no attribute {attr!r} (problem reference {reference!r})")
    value = getattr(module, attr)
    entry = value if isinstance(value, ProblemEntry) else getattr(value, _ENTRY_ATTRIBUTE, None)
    if entry is not None:
        return dataclasses.replace(entry, name=reference, source=source)
    return entry_from_factory(value, name=reference, source=source)


def _import_module(target: str):
    """The module ``target``, or None if neither it nor a package above it can be found (any
    other failure, its own code's included, is a ``ValueError`` saying where it came from).
    A module this call imports records the digest of its file (:func:`loaded_digest`)."""
    try:
        fresh = target not in sys.modules
        digest = file_digest(_module_file(target)) if fresh else None
        module = importlib.import_module(target)
        if digest is not None and not hasattr(module, _DIGEST):
            setattr(module, _DIGEST, digest)
        return module
    except Exception as error:
        missing = getattr(error, "name", None) if isinstance(error, ModuleNotFoundError) else None
        if missing is not None and (target + ".").startswith(missing + "."):
            return None
        raise ValueError(_user_code_failed(f"importing module {target!r}", error)) from error


def source_file(source: str) -> pathlib.Path | None:
    """The file a problem's source (:attr:`ProblemEntry.source`) is read from: the file of a
    file reference, the module's file of ``module:attr``; None if it cannot be found."""
    if is_file_reference(source):
        return _file_of(source)
    return _module_file(source.rpartition(":")[0])


def _module_file(name: str) -> pathlib.Path | None:
    """The file module ``name`` is (or would be) imported from, without running it."""
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    return pathlib.Path(spec.origin) if spec is not None and spec.origin else None


def is_file_reference(reference: str) -> bool:
    """Whether ``reference`` names a file (``path/file.py:attr``) rather than a module."""
    target = reference.rpartition(":")[0]
    return target.endswith(".py") or "/" in target or os.sep in target


def _file_of(reference: str) -> pathlib.Path:
    # resolved: "sub/../lab.py" and "lab.py" are one file, imported as one module
    return pathlib.Path(reference.rpartition(":")[0]).expanduser().resolve()


_DIGEST = "__stso_sha256__"  # on a module: the SHA-256 of the file it was imported from


def file_digest(path: pathlib.Path | None) -> str | None:
    """The SHA-256 (hex) of the file at ``path``; None if there is none or it cannot be read."""
    try:
        return None if path is None else hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


def loaded_digest(source: str | None) -> str | None:
    """The SHA-256 of the file the module of a problem's ``source`` was imported from in this
    process, if the library imported it (a module imported elsewhere, or not yet: None)."""
    if source is None:
        return None
    if is_file_reference(source):
        module = sys.modules.get(_file_module_name(_file_of(source)))
    else:
        module = sys.modules.get(source.rpartition(":")[0])
    return getattr(module, _DIGEST, None)


def _file_module_name(path: pathlib.Path) -> str:
    digest = hashlib.sha1(str(path).encode()).hexdigest()[:10]
    return f"stso_problem_{''.join(c if c.isalnum() else '_' for c in path.stem)}_{digest}"


def _import_file(path: pathlib.Path):
    """Import ``path`` as a module of its own: once per file and process, and again when the
    file has changed since (an edit in a notebook's session builds the edited problem). Its
    folder goes to the front of ``sys.path``, as Python does for a script, so that it can
    import modules beside it."""
    name = _file_module_name(path)
    content = file_digest(path)  # None: the import below says what is wrong with the file
    previous = sys.modules.get(name)
    if previous is not None and getattr(previous, _DIGEST, None) == content:
        return previous
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ValueError(f"problem file {path} cannot be imported")
    folder = str(path.resolve().parent)
    if folder not in sys.path:  # as for a script: the file imports modules beside it
        sys.path.insert(0, folder)
    module = importlib.util.module_from_spec(spec)
    setattr(module, _DIGEST, content)
    sys.modules[name] = module  # before running it: dataclasses look their module up
    try:
        spec.loader.exec_module(module)
    except BaseException as error:
        if previous is None:
            del sys.modules[name]
        else:
            sys.modules[name] = previous
        if isinstance(error, Exception):
            message = _user_code_failed(f"importing problem file {path}", error)
            raise ValueError(message) from error
        raise
    return module


def _source_of(factory: Callable) -> str | None:
    """Where a fresh process imports ``factory`` from: the absolute file of a script or a
    top-level module (``/lab/my_ac.py:build``), ``package.module:attr`` for a module of a
    package (its relative imports need the package); None for the library's own problems."""
    module_name = getattr(factory, "__module__", None)
    qualname = getattr(factory, "__qualname__", "")
    if not module_name or "." in qualname or "<" in qualname:
        return None
    if module_name.startswith("stso_jax."):
        return None
    file = getattr(sys.modules.get(module_name), "__file__", None)
    if "." not in module_name and file:
        return f"{pathlib.Path(file).resolve()}:{qualname}"
    return f"{module_name}:{qualname}"


def _qualified(factory) -> str:
    return f"{getattr(factory, '__module__', '')}.{getattr(factory, '__qualname__', '')}"


def _load_builtin() -> None:
    # the library's problems register themselves when their package is imported
    importlib.import_module("stso_jax.problems")
