"""The control thread's scheduling (handbus.daemon.control_thread): HANDBUS_RT_PRIORITY
puts that thread, and only it, under SCHED_FIFO when the process may; else it says so."""

from __future__ import annotations

import logging
import os
import threading

from handbus.daemon.control_thread import ControlThread
from handbus.daemon.daemon import DaemonOptions


def _fifo_allowed() -> bool:
    result = []

    def probe():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            result.append(True)
        except OSError:
            result.append(False)

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return result[0]


def _policy_in(control: ControlThread) -> int:
    seen, done = [], threading.Event()
    control.call_soon(lambda: (seen.append(os.sched_getscheduler(0)), done.set()))
    assert done.wait(10)
    return seen[0]


def test_rt_priority_puts_the_control_thread_alone_under_sched_fifo_or_warns(caplog):
    before = os.sched_getscheduler(0)
    with caplog.at_level(logging.INFO, logger="handbus.realtime"):
        control = ControlThread("test-rt", switch_interval_s=None, rt_priority=5).start()
    try:
        policy = _policy_in(control)
        if _fifo_allowed():
            assert policy == os.SCHED_FIFO and "SCHED_FIFO priority 5" in caplog.text
        else:
            assert policy == before and "stays at normal priority" in caplog.text
        assert os.sched_getscheduler(0) == before          # the main thread is untouched
    finally:
        control.stop()
    plain = ControlThread("test-plain", switch_interval_s=None).start()
    try:
        assert _policy_in(plain) == before
    finally:
        plain.stop()


def test_the_priority_comes_from_the_environment_and_a_bad_value_is_ignored(monkeypatch):
    monkeypatch.setenv("HANDBUS_RT_PRIORITY", "20")
    assert DaemonOptions(rig_path="x").rt_priority == 20
    for bad in ("0", "100", "high"):
        monkeypatch.setenv("HANDBUS_RT_PRIORITY", bad)
        assert DaemonOptions(rig_path="x").rt_priority is None
    monkeypatch.delenv("HANDBUS_RT_PRIORITY")
    assert DaemonOptions(rig_path="x").rt_priority is None
