"""SIGINT, SIGTERM and SIGHUP as requests to stop, delivered where stopping is safe.

Inside :func:`handled` (the training loop, ``stso`` commands):

* in a :func:`soft` section (the iterations of a training loop) the first signal only sets a
  flag, :func:`stop_requested`; the loop checks it between iterations, saves a checkpoint and
  returns. A second signal raises ``KeyboardInterrupt`` at once (the loop still saves the last
  completed iteration);
* elsewhere (compiling, evaluating, drawing) a signal raises ``KeyboardInterrupt`` at once;
* in a :func:`critical` section (writing a checkpoint) every signal waits for the end of the
  section, so a checkpoint is never cut in half; after a session's last checkpoint it only
  requests a stop, so that the session can say how it ended.

SIGHUP (a closed terminal or ssh session) is treated like SIGTERM; :func:`hung_up` tells the
loop to stop writing progress to the terminal that is gone. Handlers are installed only on
the main thread (Python allows no other) and restored on exit.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading

SIGNALS = tuple(
    s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s is not None
)


@dataclasses.dataclass
class _State:
    installed: bool = False
    count: int = 0
    signum: int | None = None
    requested: bool = False
    pending: bool = False
    soft_depth: int = 0
    critical_depth: int = 0


_STATE = _State()


def _deliver() -> None:
    # requested either way: a KeyboardInterrupt raised where Python swallows it (a garbage-
    # collection callback, a __del__) still stops the next soft section
    _STATE.requested = True
    if _STATE.soft_depth > 0 and _STATE.count == 1:
        return
    raise KeyboardInterrupt


def _handler(signum, frame) -> None:
    _STATE.count += 1
    _STATE.signum = signum
    if _STATE.critical_depth > 0:
        _STATE.pending = True
        return
    _deliver()


@contextlib.contextmanager
def handled():
    """Route SIGINT, SIGTERM and SIGHUP through this module while the block runs (nested use
    shares one installation; off the main thread the block runs with Python's defaults)."""
    if _STATE.installed or threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    for s in SIGNALS:
        signal.signal(s, _handler)
    _STATE.__init__()
    _STATE.installed = True
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        _STATE.__init__()


@contextlib.contextmanager
def soft():
    """A section where the first signal only requests a stop (:func:`stop_requested`)."""
    _STATE.soft_depth += 1
    try:
        yield
    finally:
        _STATE.soft_depth -= 1


@contextlib.contextmanager
def critical(*, absorb: bool = False):
    """A section no signal interrupts; one that arrives inside is delivered at its end.

    ``absorb``: it only requests a stop instead (:func:`stop_requested`), second signal or
    not: for the last checkpoint of a session, after which the session ends anyway and has
    its summary to write (a second Ctrl-C there cut that, and the message naming the
    checkpoint)."""
    _STATE.critical_depth += 1
    try:
        yield
    finally:
        _STATE.critical_depth -= 1
        if _STATE.critical_depth == 0 and _STATE.pending:
            _STATE.pending = False
            if absorb:
                _STATE.requested = True
            else:
                _deliver()


def stop_requested() -> bool:
    """Whether a signal asked the running loop to stop."""
    return _STATE.requested


def signal_name() -> str:
    """Name of the last signal received (``"SIGINT"``, ...), or ``"KeyboardInterrupt"`` when
    none was (the exception was raised by code, e.g. a training callback)."""
    if _STATE.signum is None:
        return "KeyboardInterrupt"
    return signal.Signals(_STATE.signum).name


def hung_up() -> bool:
    """Whether the last signal was SIGHUP (the terminal is gone)."""
    return _STATE.signum is not None and _STATE.signum == getattr(signal, "SIGHUP", None)
