"""The control thread's scheduling (handbus.daemon.control_thread): HANDBUS_RT_PRIORITY
puts that thread, and only it, under SCHED_FIFO when the process may; else it says so.
HANDBUS_RT_CPUS pins that thread, and only it, to the CPUs given."""

from __future__ import annotations

import logging
import os
import threading

import pytest

from handbus.daemon.control_thread import ControlThread
from handbus.daemon.daemon import DaemonOptions
from handbus.realtime import parse_cpus, pin_thread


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


def _in_thread(control: ControlThread, ask):
    """``ask()`` called on the control thread (the scheduling calls take 0: the caller)."""
    seen, done = [], threading.Event()
    control.call_soon(lambda: (seen.append(ask()), done.set()))
    assert done.wait(10)
    return seen[0]


def _policy_in(control: ControlThread) -> int:
    return _in_thread(control, lambda: os.sched_getscheduler(0))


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


def _affinity_in(control: ControlThread) -> set[int]:
    return _in_thread(control, lambda: os.sched_getaffinity(0))


def test_rt_cpus_pin_the_control_thread_alone(caplog):
    before = os.sched_getaffinity(0)
    target = frozenset({max(before)})
    with caplog.at_level(logging.INFO, logger="handbus.realtime"):
        control = ControlThread("test-pin", switch_interval_s=None, rt_cpus=target).start()
    try:
        assert _affinity_in(control) == target
        assert f"runs on CPU(s) {max(before)}" in caplog.text
        assert os.sched_getaffinity(0) == before          # the main thread is untouched
    finally:
        control.stop()


def test_the_cpus_come_from_the_environment_and_a_bad_or_absent_one_is_ignored(monkeypatch, caplog):
    last = (os.cpu_count() or 1) - 1
    monkeypatch.setenv("HANDBUS_RT_CPUS", str(last))
    assert DaemonOptions(rig_path="x").rt_cpus == frozenset({last})
    monkeypatch.setenv("HANDBUS_RT_CPUS", f"0-{last + 5}")       # the ones this machine has
    assert DaemonOptions(rig_path="x").rt_cpus == frozenset(range(last + 1))
    with caplog.at_level(logging.WARNING, logger="handbus.realtime"):
        for bad in ("one", "3-1", f"{last + 1}"):
            monkeypatch.setenv("HANDBUS_RT_CPUS", bad)
            assert DaemonOptions(rig_path="x").rt_cpus is None
    assert "HANDBUS_RT_CPUS ignored" in caplog.text and "this machine has CPUs" in caplog.text
    monkeypatch.delenv("HANDBUS_RT_CPUS")
    assert DaemonOptions(rig_path="x").rt_cpus is None
    assert pin_thread(None, "nothing") is False


def test_cpu_lists_and_ranges_parse_and_bad_ones_say_what_to_write():
    assert parse_cpus("1") == {1} and parse_cpus("0,2") == {0, 2} and parse_cpus("2-4") == {2, 3, 4}
    assert parse_cpus("0, 2-3") == {0, 2, 3}
    for bad in ("", "a", "1-", "-1", "1,,2"):
        with pytest.raises(ValueError, match="write CPU numbers"):
            parse_cpus(bad)
    with pytest.raises(ValueError, match="backwards"):
        parse_cpus("3-1")


def test_a_recorder_started_by_a_real_time_control_thread_writes_at_normal_priority(tmp_path):
    """Threads inherit their creator's SCHED_FIFO: the recorder's writer, started by the
    control thread (record_start runs there), drops it (realtime.as_ordinary_thread), so a
    disk write never holds the loop's priority."""
    from handbus.recording import Recorder

    if not _fifo_allowed():
        pytest.skip("SCHED_FIFO needs root or CAP_SYS_NICE here")
    control = ControlThread("test-rec", switch_interval_s=None, rt_priority=5).start()
    try:
        rec = _in_thread(control, lambda: (r := Recorder(tmp_path / "rec", rig_name="t"), r.start(None), r)[2])
        assert _policy_in(control) == os.SCHED_FIFO
        policy = None
        for _ in range(200):              # the writer drops it as its first step
            policy = os.sched_getscheduler(rec._thread.native_id)
            if policy == os.SCHED_OTHER:
                break
            threading.Event().wait(0.01)
        assert policy == os.SCHED_OTHER
        rec.stop_sync()
    finally:
        control.stop()
