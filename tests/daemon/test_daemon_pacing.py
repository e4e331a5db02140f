"""hand-daemon --pacing: the loop clocked by the kernel's timerfd (the default) or by the
sleep-and-spin ticker; info says which, and either way the loop runs at the rig period and
the daemon stops cleanly. Against the real hand-daemon --sim and Mosquitto. (How well each
keeps time is a benchmark's matter: python -m handbus.daemon.bench --pacing timerfd spin.)"""

from __future__ import annotations

import pytest

from daemon_fixtures import Api, DaemonProcess, broker  # noqa: F401 (fixture)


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


def test_an_unknown_pacing_is_bad_input(capsys):
    from handbus.daemon.main import main

    with pytest.raises(SystemExit) as exc:
        main(["--rig", "reference", "--sim", "--pacing", "busy"])
    assert exc.value.code == 2
    assert "invalid choice: 'busy'" in capsys.readouterr().err
