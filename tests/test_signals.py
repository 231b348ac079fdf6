"""Signals as stop requests: where they are delivered (a soft section asks, a critical one
waits, elsewhere they interrupt), and that the handlers are put back."""

import os
import signal

import pytest

from stso_jax.training import signals


def deliver(signum=signal.SIGTERM):
    os.kill(os.getpid(), signum)


def test_a_soft_section_turns_the_first_signal_into_a_request_and_the_second_into_an_interrupt():
    with signals.handled():
        with signals.soft():
            deliver()
            assert signals.stop_requested() and signals.signal_name() == "SIGTERM"
            with pytest.raises(KeyboardInterrupt):
                deliver(signal.SIGINT)
    assert not signals.stop_requested()  # a new installation starts afresh


def test_a_critical_section_holds_every_signal_until_it_ends():
    finished = []
    with signals.handled():
        with pytest.raises(KeyboardInterrupt):
            with signals.critical():
                deliver()
                deliver()
                finished.append(True)  # reached: the signals wait
        assert finished == [True]
    with signals.handled():
        with signals.soft(), signals.critical():
            deliver(signal.SIGHUP)  # the first signal of this installation: a request
        assert signals.stop_requested() and signals.hung_up()


def test_outside_a_soft_section_a_signal_interrupts_at_once_and_handlers_are_restored():
    before = signal.getsignal(signal.SIGTERM)
    with signals.handled():
        assert signal.getsignal(signal.SIGTERM) is not before
        with pytest.raises(KeyboardInterrupt):
            deliver()
    assert signal.getsignal(signal.SIGTERM) is before
    assert signals.signal_name() == "KeyboardInterrupt"  # no signal since the reset


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_an_interrupt_python_swallows_still_stops_the_next_soft_section():
    """A KeyboardInterrupt raised inside a ``__del__`` or a garbage-collection callback is
    printed and dropped by Python; the signal still counts as a request to stop."""

    class Dropping:
        def __del__(self):
            deliver()  # the handler runs here, and Python drops what it raises

    with signals.handled():
        Dropping()  # noqa: B018 (deleted at once)
        with signals.soft():
            assert signals.stop_requested()
