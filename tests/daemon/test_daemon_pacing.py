"""hand-daemon --pacing: the loop clocked by the kernel's timerfd (the default) or by the
sleep-and-spin ticker; info says which, and either way the loop runs at the rig period and
the daemon stops cleanly. And --idle-rate: a ready rig with nothing to do ticks every n-th
period, and is back at every period as soon as it is armed. Against the real hand-daemon
--sim and Mosquitto. (How well each keeps time, and what idling saves, is a benchmark's
matter: python -m handbus.daemon.bench --pacing timerfd spin.)"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from daemon_fixtures import Api, DaemonProcess, broker, running_daemon  # noqa: F401 (fixture)

T = 0.002     # the reference rig's period


@pytest.mark.parametrize("pacing", ["timerfd", "spin", None])
async def test_info_says_how_the_loop_is_clocked_and_the_loop_runs(broker, tmp_path, pacing):
    rig = f"pace{pacing or 'default'}"
    extra = ("--pacing", pacing) if pacing else ()
    d = DaemonProcess(broker, rig, tmp_path, *extra)
    try:
        d.wait_ready()
        async with Api(broker, rig) as api:
            await api.subscribe("telemetry/loop")
            info = await api.ok("info")
            assert info["pacing"] == (pacing or "timerfd"), info
            first = await api.wait_for(lambda: api.telemetry("loop"), what="loop telemetry")
            iterations = first[-1]["iterations"]
            # half a second of rig time more, at 2 ms: the loop turns (no rate asserted)
            await api.wait_for(lambda: api.telemetry("loop")[-1]["iterations"] > iterations + 250,
                               what="the loop iterating")
            assert api.telemetry("loop")[-1]["rate_hz"] > 0
    finally:
        code = d.terminate()
    assert code == 0, d.log()


def _ticks_per_period(loop_messages: list[dict]) -> float:
    """Loop iterations per period of rig time between the first and last loop message: 1 at
    the control rate (less when ticks came late), 1/stride idle. Counts, not wall-clock."""
    first, last = loop_messages[0], loop_messages[-1]
    return (last["iterations"] - first["iterations"]) / ((last["t"] - first["t"]) / T)


def _at_least(n: int, messages: list[dict]) -> list[dict] | None:
    return messages if len(messages) >= n else None


async def test_an_idle_rig_ticks_every_fifth_period_and_an_armed_one_every_period(broker, tmp_path):
    """Ready with the drives disabled: stride 5 (the default telemetry's decimations 10, 25,
    50 and 500 periods have 5 as their largest common divisor under --idle-rate 50's 10), so
    at most one iteration per five periods of rig time, while every stream keeps its rate in
    rig time. Armed: every period. Disarmed: idle again."""
    with running_daemon(broker, "idle1", tmp_path):
        async with Api(broker, "idle1") as api:
            await api.subscribe("telemetry/loop")
            await api.subscribe("telemetry/ft_left")
            idle = await api.wait_for(lambda: _at_least(3, [m for m in api.telemetry("loop") if m["stride"] == 5]),
                                      what="three idle loop messages")
            assert _ticks_per_period(idle) <= 0.2 + 1e-9, idle
            seen = len(api.telemetry("ft_left"))
            await api.wait_for(lambda: len(api.telemetry("ft_left")) > seen + 100, timeout_s=30,
                               what="100 more F/T samples")
            ft = api.telemetry("ft_left")[-100:]
            # 50 Hz in rig time, idle or not: 99 intervals of 20 ms on average
            assert (ft[-1]["t"] - ft[0]["t"]) / 99 == pytest.approx(0.02, rel=0.05)

            await api.ok("arm")
            api.messages["telemetry/loop"] = []
            armed = await api.wait_for(lambda: _at_least(2, [m for m in api.telemetry("loop") if m["stride"] == 1]),
                                       what="two loop messages at the control rate")
            assert _ticks_per_period(armed) > 0.2, armed

            await api.ok("disarm")
            api.messages["telemetry/loop"] = []
            await api.wait_for(lambda: [m for m in api.telemetry("loop") if m["stride"] == 5],
                               what="the loop idle again after disarm")


async def test_idle_rate_zero_keeps_the_control_rate(broker, tmp_path):
    with running_daemon(broker, "idle0", tmp_path, "--idle-rate", "0"):
        async with Api(broker, "idle0") as api:
            await api.subscribe("telemetry/loop")
            loop = await api.wait_for(lambda: _at_least(3, api.telemetry("loop")), what="three loop messages")
            assert {m["stride"] for m in loop} == {1}
            assert _ticks_per_period(loop) > 0.2, loop


def _children(pid: int) -> list[int]:
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="a reserved core needs two")
async def test_a_reserved_core_holds_the_control_and_main_threads_and_no_child(broker, tmp_path):
    """HANDBUS_RT_CPUS (realtime.py): the control thread and the main thread, which share
    the interpreter lock, run on the reserved core; the link process and hand-sim are put
    back where the daemon was started."""
    last = os.cpu_count() - 1
    with running_daemon(broker, "pin1", tmp_path, env={"HANDBUS_RT_CPUS": str(last)}) as d:
        async with Api(broker, "pin1") as api:
            await api.ok("info")            # up and serving
        pid = d.proc.pid
        threads = {int(t.name): os.sched_getaffinity(int(t.name)) for t in Path(f"/proc/{pid}/task").iterdir()}
        assert threads[pid] == {last}, threads
        assert sum(cpus == {last} for cpus in threads.values()) >= 2, threads      # main + control
        children = _children(pid)
        assert len(children) >= 2, children                                         # link, hand-sim
        assert all(os.sched_getaffinity(c) == os.sched_getaffinity(0) for c in children)
        log = d.log()
        assert f"the control thread runs on CPU(s) {last}" in log and f"main thread runs on CPU(s) {last}" in log


@pytest.mark.parametrize("rate", ["-1", "fast", "nan"])
def test_a_bad_idle_rate_is_bad_input(capsys, rate):
    from handbus.daemon.main import main

    with pytest.raises(SystemExit) as exc:
        main(["--rig", "reference", "--sim", "--idle-rate", rate])
    assert exc.value.code == 2
    assert "--idle-rate" in capsys.readouterr().err


def test_an_unknown_pacing_is_bad_input(capsys):
    from handbus.daemon.main import main

    with pytest.raises(SystemExit) as exc:
        main(["--rig", "reference", "--sim", "--pacing", "busy"])
    assert exc.value.code == 2
    assert "invalid choice: 'busy'" in capsys.readouterr().err
