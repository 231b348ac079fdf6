"""Files written atomically: a temporary file beside the target, renamed over it.

A crash or a full disk leaves the previous version of a file or nothing, never a partial file.
Failures of the file system (disk full, permission denied) raise :class:`RunIOError`, an
``OSError`` whose message names the file. No JSON file written here holds NaN or Infinity: a
non-finite number is written as ``null``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import pathlib
import re
import secrets


class RunIOError(OSError):
    """A file of the run could not be written or read (disk full, permission, ...)."""


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; on a clean exit it is renamed to ``path``
    (atomically), on an error removed. An ``OSError`` becomes :class:`RunIOError`."""
    path = pathlib.Path(path)
    try:
        temporary = _new_file(path)
    except OSError as error:
        raise io_error(error, path) from None
    try:
        yield temporary
        with open(temporary, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(temporary, path)
    except OSError as error:
        temporary.unlink(missing_ok=True)
        raise io_error(error, path) from None
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


#: the name of a temporary file :func:`atomic_path` writes beside ``NAME``
#: (``.NAME.HEX.tmp.EXT``): what a killed write leaves, which the run's next writer deletes
TEMPORARY_FILE = re.compile(r"\..+\.[0-9a-f]{12}\.tmp(\.\w+)?")


def _new_file(path: pathlib.Path) -> pathlib.Path:
    """A new, empty file beside ``path`` with a name no other writer picks. Created with mode
    0666 less the umask, as any new file of the process (``tempfile.mkstemp`` would make it
    private, 0600), so that collaborators can read a run's files."""
    while True:
        temporary = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp{path.suffix}")
        try:
            descriptor = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(descriptor)
        return temporary


def write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as temporary:
        temporary.write_bytes(data)


def write_text(path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


def write_json(path, value) -> None:
    """Write ``value`` as indented JSON, non-finite numbers as ``null``, atomically."""
    write_text(path, json.dumps(finite_json(value), indent=2, allow_nan=False) + "\n")


def finite_json(value):
    """``value`` with every non-finite float replaced by None (recursively; NumPy scalars and
    arrays become Python numbers and lists)."""
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):
        value = value.tolist()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): finite_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_json(v) for v in value]
    return value


def io_error(error: OSError, path) -> RunIOError:
    reason = error.strerror or str(error)
    return RunIOError(error.errno, f"cannot write {path}: {reason}")
