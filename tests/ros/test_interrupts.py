"""How a run takes signals (pbetc_ros.orchestration.Interrupts), in-process: the first ends the run, none
cuts its teardown short."""
import signal

import pytest

from pbetc_ros.orchestration import Interrupts


def test_the_first_signal_interrupts_the_rest_wait_for_the_end_of_the_run():
    before = signal.getsignal(signal.SIGINT)
    torn_down = []
    with pytest.raises(KeyboardInterrupt):  # the one delivered after the block
        with Interrupts():
            with pytest.raises(KeyboardInterrupt):
                signal.raise_signal(signal.SIGINT)  # the first: ends the run
            signal.raise_signal(signal.SIGINT)  # during the teardown: kept
            torn_down.append(True)
    assert torn_down == [True]
    assert signal.getsignal(signal.SIGINT) is before


def test_a_sigterm_after_ctrl_c_is_the_one_delivered_after_the_run():
    got = []
    previous = signal.signal(signal.SIGTERM, lambda n, f: got.append(n))
    try:
        with pytest.raises(KeyboardInterrupt):
            with Interrupts():
                signal.raise_signal(signal.SIGINT)
        assert got == []
        with Interrupts() as interrupts:
            interrupts.closing()  # the run has ended: its teardown
            signal.raise_signal(signal.SIGINT)
            signal.raise_signal(signal.SIGTERM)
            assert got == []
        assert got == [signal.SIGTERM]  # ends the process as SIGTERM says, not as the Ctrl-C before it
    finally:
        signal.signal(signal.SIGTERM, previous)
