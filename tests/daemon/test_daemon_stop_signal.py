"""The e-stop's latch (handbus.daemon.stop_signal) on a real control thread: an e-stop
tripped from another thread is acted on before anything that was already queued on the
control thread, and once however many entry points look at it."""

from __future__ import annotations

import threading

from handbus.daemon.control_thread import ControlThread
from handbus.daemon.stop_signal import StopSignal


def test_the_stop_runs_before_every_request_queued_ahead_of_it_and_only_once():
    control = ControlThread("test-control", switch_interval_s=None).start()
    try:
        log: list[str] = []
        signal = StopSignal(control.call_soon)

        def take() -> None:                  # what each of the daemon's entry points does first
            for source in signal.take():
                log.append(f"stop:{source}")

        signal.on_wake = take

        def request(i: int) -> None:         # a request starting on the control thread
            take()
            log.append(f"request:{i}")

        gate, blocked = threading.Event(), threading.Event()
        control.call_soon(lambda: (blocked.set(), gate.wait(10)))   # the loop busy with something
        assert blocked.wait(10)
        for i in range(100):                 # requests decoded and handed over before the estop
            control.call_soon(request, i)
        signal.trip("cmd/estop")             # the link's receive path
        done = threading.Event()
        control.call_soon(done.set)
        gate.set()
        assert done.wait(10)
        assert log[0] == "stop:cmd/estop", log[:3]
        assert log.count("stop:cmd/estop") == 1 and len(log) == 101, log
        assert log[1:] == [f"request:{i}" for i in range(100)]       # the requests still run, in order, after it
        assert signal.tripped == signal.taken == 1 and not signal.pending
    finally:
        control.stop()


def test_a_trip_while_the_control_loop_is_not_running_is_kept_for_its_first_take():
    signal = StopSignal(lambda fn: (_ for _ in ()).throw(RuntimeError("not running")))
    signal.on_wake = lambda: None
    signal.trip("early")                     # never raises into the link
    signal.trip("again")
    assert signal.pending and signal.take() == ["early", "again"] and not signal.pending
