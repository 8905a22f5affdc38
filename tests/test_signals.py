"""``fleet.signals.stop_on_signals``: a real SIGTERM / SIGINT sent to this process."""

import os
import signal

import pytest

from fleet.signals import stop_on_signals


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_sets_the_event_calls_back_and_the_old_handler_returns(signum: int) -> None:
    before = signal.getsignal(signum)
    calls: list[str] = []
    with stop_on_signals(lambda: calls.append("stop")) as stop:
        assert not stop.is_set()
        os.kill(os.getpid(), signum)
        # Python runs the handler on the main thread before the next bytecode after the kill.
        assert stop.wait(5.0)
    assert calls == ["stop"]
    assert signal.getsignal(signum) is before


def test_the_old_handlers_return_after_an_error() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(RuntimeError, match="boom"), stop_on_signals():
        raise RuntimeError("boom")
    assert signal.getsignal(signal.SIGTERM) is before
