"""The drives stop when the host dies (CiA 301 heartbeat consumer 0x1016, CiA 402 0x6007).

hand-sim runs the reference rig in its own process (free-running: the world keeps moving
without SYNC, as a real drive's does) on a private udp_multicast port. A second process, the
"host", runs the drivers (handbus.devices.rig.Rig: bring-up, its heartbeat, SYNC) and jogs
the gripper. This test process only listens to the bus (and, at the end, asks over SDO).
The host is killed with SIGKILL mid-jog: no clean close, no last frame.

The stop is timed in emulated time, on the drive's own clock: hand-sim reports, at exit,
each heartbeat event with the time the drive handled the host's last heartbeat, its
deadline (that + the consumer time) and the tick that reacted. Bus-time figures (frame
timestamps in this process) are printed, never asserted on: a loaded machine may delay
any process, not the logic.

Before this, the drive ignored 0x1016 and the host sent no heartbeat: the gripper ran on
until its RPDO/SYNC watchdog (500 ms, EMCY 0x8250), and a rig without one ran on for ever.
NMT reset communication also wiped 0x6060/0x6083; CiA 301 restores only 0x1000-0x1FFF.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from hand_sim_process import start_hand_sim as start_process
from handbus.bus import BusConfig, FramePump, open_bus
from handbus.bus.config import free_udp_port
from handbus.devices.network.sdo_client import SdoClient
from handbus.protocol import od_index as odi
from handbus.protocol.cia402 import PowerState, decode_state
from handbus.protocol.cob_id import NMT_ID
from handbus.protocol.eds import packaged_eds
from handbus.protocol.emcy import EmcyCode, decode_emcy
from handbus.protocol.nmt import NmtCommand, encode_nmt
from handbus.rig_file import load_rig

import can

ROOT = Path(__file__).resolve().parents[2]
REFERENCE_RIG = ROOT / "rigs" / "reference.toml"
SAFETY_S = 20.0          # upper bound on any wait; never an assertion on speed
GRIPPER, TABLE = 1, 2

HOST = r"""
import asyncio, sys
from handbus.devices.rig import Rig
from handbus.protocol.cia402 import Mode
from handbus.rig_file import load_rig

async def main(rig_path, port):
    spec = load_rig(rig_path).with_bus(interface="udp_multicast", options={"port": port}).with_clock("free-running")
    rig = await Rig.open(spec)
    await rig.bring_up(presence_timeout_s=20.0)
    rig.start_sync()
    gripper = rig.servo()
    await rig.enable(gripper, Mode.CYCLIC_SYNC_VELOCITY, timeout_s=20.0)
    said = False
    while True:                      # jog until killed
        gripper.command_velocity(20.0)
        if not said and gripper.velocity > 10.0:
            print("jogging", flush=True)
            said = True
        await asyncio.sleep(0.002)

asyncio.run(main(sys.argv[1], int(sys.argv[2])))
"""


def start_hand_sim(port: int) -> subprocess.Popen:
    return start_process(REFERENCE_RIG, "--interface", "udp_multicast", "--port", str(port), "--clock", "free-running")


def final_status(proc: subprocess.Popen) -> dict:
    """SIGTERM hand-sim and return the JSON status line it prints on the way out."""
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=SAFETY_S)
    lines = [line for line in out.splitlines() if line.startswith("{")]
    assert lines, f"hand-sim printed no status: {err[-2000:]}"
    return json.loads(lines[-1])


class Listener:
    """Every frame on the bus, with its receive timestamp (bus time in this process)."""

    def __init__(self, pump: FramePump):
        self.frames: list[tuple[float, int, bytes]] = []
        self._untap = pump.subscribe_all(lambda m: self.frames.append((m.timestamp, m.arbitration_id, bytes(m.data))))

    def of(self, arbitration_id: int) -> list[tuple[float, bytes]]:
        return [(t, d) for t, i, d in list(self.frames) if i == arbitration_id]

    def emcys(self, node_id: int) -> list[tuple[float, int]]:
        return [(t, decode_emcy(d).code) for t, d in self.of(0x80 + node_id)]

    def close(self) -> None:
        self._untap()


async def wait_for(condition, what: str) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + SAFETY_S
    while not condition():
        if loop.time() > deadline:
            raise AssertionError(f"not seen within {SAFETY_S:g} s: {what}")
        await asyncio.sleep(0.01)


class HostStalled(Exception):
    """The host was held (a busy machine) longer than the drives' consumer time before it was
    killed: the drives rightly stopped then, and the run says nothing about the kill."""


#: Runs of the kill scenario before a host that keeps being stalled fails the test.
ATTEMPTS = 3


async def test_killing_the_host_mid_jog_stops_the_drive_within_its_consumer_time():
    stalls = []
    for _ in range(ATTEMPTS):
        try:
            await kill_mid_jog(free_udp_port())
            return
        except HostStalled as exc:
            stalls.append(str(exc))
            print(f"\nretrying: {exc}")
    pytest.fail(f"the host was stalled before the kill in all {ATTEMPTS} runs (machine too busy): {stalls}")


def host_stall(listen: Listener, master: int, consumer_s: float, node_ids) -> str | None:
    """Why the run cannot judge the kill, if the drives saw the host lost before it."""
    early = [n for n in node_ids if EmcyCode.HEARTBEAT_ERROR in [c for _, c in listen.emcys(n)]]
    stamps = [t for t, _ in listen.of(0x700 + master)]
    gap = max((b - a for a, b in zip(stamps, stamps[1:])), default=0.0)
    if early or gap > consumer_s:
        return (f"host heartbeat gap {gap * 1000:.0f} ms before the kill (consumer time "
                f"{consumer_s * 1000:.0f} ms), EMCY 0x8130 already from nodes {early}")
    return None


async def kill_mid_jog(port: int) -> None:
    spec = load_rig(REFERENCE_RIG)
    master = spec.master.node_id
    consumer_s = spec.node("gripper").consumer_heartbeat_ms / 1000.0
    assert 0 < consumer_s <= 0.1, "the packaged rig must stop its drives within 100 ms of host loss"
    sim = start_hand_sim(port)
    host = None
    bus = open_bus(BusConfig.resolve(spec.with_bus(interface="udp_multicast", options={"port": port}).bus,
                                     source="test"))
    pump = FramePump(bus, owns_bus=True)
    pump.start()
    listen = Listener(pump)
    status = None
    bus_last_beat, bus_beats = 0.0, 0
    try:
        host = subprocess.Popen([sys.executable, "-c", HOST, str(REFERENCE_RIG), str(port)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
        line = await asyncio.wait_for(asyncio.to_thread(host.stdout.readline), SAFETY_S * 3)
        if line.strip() == "jogging":
            await asyncio.sleep(0.3)                                     # mid-jog
        stalled = host_stall(listen, master, consumer_s, (GRIPPER, TABLE))
        if stalled:
            raise HostStalled(stalled)
        assert line.strip() == "jogging", f"the host did not jog: {line!r} {host.stderr.read()[-3000:] if host.poll() is not None else ''}"
        os.kill(host.pid, signal.SIGKILL)
        host.wait(SAFETY_S)
        await wait_for(lambda: EmcyCode.HEARTBEAT_ERROR in [c for _, c in listen.emcys(GRIPPER)],
                       "EMCY 0x8130 from the gripper after the host was killed")
        await wait_for(lambda: EmcyCode.HEARTBEAT_ERROR in [c for _, c in listen.emcys(TABLE)],
                       "EMCY 0x8130 from the table")

        # The drive stopped by itself: quick stop (0x6007 = 3) ramps the jog to zero, then
        # (0x605A = 2) switch on disabled. Nobody sends SYNC or RPDOs any more.
        sdo = SdoClient(pump, GRIPPER, od=packaged_eds("servo_amp.eds", GRIPPER), timeout_s=2.0, name="gripper")
        increments_per_rad = await sdo.read(odi.ENCODER_RESOLUTION, 1) / (2 * 3.141592653589793)
        for _ in range(int(SAFETY_S / 0.05)):
            state = decode_state(await sdo.read(odi.STATUSWORD))
            velocity = await sdo.read(odi.VELOCITY_ACTUAL)
            if state == PowerState.SWITCH_ON_DISABLED:
                break
            assert state == PowerState.QUICK_STOP_ACTIVE, state
            await asyncio.sleep(0.05)
        assert state == PowerState.SWITCH_ON_DISABLED
        assert abs(velocity) / increments_per_rad < 0.05 * 20.0, velocity    # under 5 % of the 20 rad/s jog
        codes = [c for _, c in listen.emcys(GRIPPER)]
        assert EmcyCode.RPDO_TIMEOUT not in codes, "the watchdog, not the heartbeat, stopped it"

        # Bus-time figures (printed, not asserted): last host heartbeat -> EMCY 0x8130.
        beats = listen.of(0x700 + master)
        assert beats, "the host never sent its heartbeat"
        last_beat = bus_last_beat = beats[-1][0]
        bus_beats = len(beats)
        emcy_at = next(t for t, c in listen.emcys(GRIPPER) if c == EmcyCode.HEARTBEAT_ERROR)
        print(f"\nbus time: last host heartbeat -> gripper EMCY 0x8130: {(emcy_at - last_beat) * 1000:.1f} ms "
              f"(consumer time {consumer_s * 1000:.0f} ms, {len(beats)} host heartbeats seen)")
        assert emcy_at > last_beat
        sdo.close()
    finally:
        if host is not None and host.poll() is None:
            host.kill()
            host.wait(SAFETY_S)
        listen.close()
        await pump.stop()
        if sim.poll() is None:
            status = final_status(sim)

    # Emulated time, the drive's own clock: it reacted at its first tick past the deadline,
    # and the deadline is the consumer time after the host's last heartbeat it handled.
    assert status is not None
    for name in ("gripper", "table"):
        report = status["heartbeat_consumers"][name]
        assert report["watched"] == {str(master): pytest.approx(consumer_s)}
        (event,) = report["events"]
        assert event["producer"] == master
        assert event["deadline"] - event["last_seen"] == pytest.approx(consumer_s)
        assert event["deadline"] - event["last_seen"] <= 0.1
        assert event["on_first_tick"], event
        assert event["state_after"] in ("QUICK_STOP_ACTIVE", "SWITCH_ON_DISABLED")
        print(f"emulated time: {name} reacted {event['latency_s'] * 1000:.1f} ms after the last host heartbeat "
              f"it handled (deadline {consumer_s * 1000:.0f} ms; tick {1000 * (event['detected'] - event['previous_tick']):.1f} ms"
              f"{', deferred after a stall of hand-sim itself' if event['deferred'] else ''})")
        # Where bus time and emulated time differ: how late hand-sim itself handled the
        # host's last heartbeat (its scheduling on this machine; a printed figure only).
        lag_ms = (event["last_seen"] + status["wall_minus_monotonic"] - bus_last_beat) * 1000.0
        print(f"  hand-sim handled the host's last heartbeat {lag_ms:.1f} ms after this process received it")
        # (a figure: a stalled hand-sim can lose datagrams from its socket on a busy machine)
        print(f"  it heard {report['heard'][str(master)]} host heartbeats, this process {bus_beats}")


async def test_reset_communication_keeps_the_application_objects_reset_node_does_not():
    port = free_udp_port()
    spec = load_rig(REFERENCE_RIG)
    sim = start_hand_sim(port)
    bus = open_bus(BusConfig.resolve(spec.with_bus(interface="udp_multicast", options={"port": port}).bus,
                                     source="test"))
    pump = FramePump(bus, owns_bus=True)
    pump.start()
    listen = Listener(pump)
    sdo = SdoClient(pump, GRIPPER, od=packaged_eds("servo_amp.eds", GRIPPER), timeout_s=2.0, name="gripper")
    try:
        await wait_for(lambda: listen.of(0x700 + GRIPPER), "the gripper's heartbeat")
        await sdo.write(odi.MODES_OF_OPERATION, 0, 9)
        await sdo.write(odi.PROFILE_ACCELERATION, 0, 123456)
        await sdo.write(odi.WATCHDOG_MS, 0, 250)
        await sdo.write(odi.PRODUCER_HEARTBEAT, 0, 30)
        await sdo.write(odi.CONSUMER_HEARTBEAT, 1, 127 << 16 | 80)
        power_on_heartbeat = spec.node("gripper").heartbeat_ms

        async def reset(command: NmtCommand) -> None:
            before = len(listen.of(0x700 + GRIPPER))
            pump.send(can.Message(arbitration_id=NMT_ID, data=encode_nmt(command, GRIPPER), is_extended_id=False))
            await wait_for(lambda: b"\x00" in [d for _, d in listen.of(0x700 + GRIPPER)[before:]], "the boot-up")

        await reset(NmtCommand.RESET_COMMUNICATION)
        # 0x1000-0x1FFF back to power-on...
        assert await sdo.read(odi.PRODUCER_HEARTBEAT) == power_on_heartbeat
        assert await sdo.read(odi.CONSUMER_HEARTBEAT, 1) == 0
        # ...the application keeps its values (it used to lose 0x6060 and 0x6083 here)
        assert await sdo.read(odi.MODES_OF_OPERATION) == 9
        assert await sdo.read(odi.MODES_DISPLAY) == 9
        assert await sdo.read(odi.PROFILE_ACCELERATION) == 123456
        assert await sdo.read(odi.WATCHDOG_MS) == 250

        await reset(NmtCommand.RESET_NODE)
        assert await sdo.read(odi.MODES_OF_OPERATION) == 0
        assert await sdo.read(odi.PROFILE_ACCELERATION) == packaged_eds("servo_amp.eds", GRIPPER)[odi.PROFILE_ACCELERATION, 0].default
        assert await sdo.read(odi.WATCHDOG_MS) == 0
    finally:
        sdo.close()
        listen.close()
        await pump.stop()
        final_status(sim)


async def test_a_clean_close_is_not_a_host_loss():
    """Rig.close stops the drives, then clears their 0x1016 before its heartbeat ends: no
    EMCY 0x8130 is left for the next host to find, and the drives watch nothing."""
    import time
    import uuid

    from handbus.devices.rig import Rig
    from handbus.firmware_sim.assembly import build_emulated_rig

    channel = f"host-loss-{uuid.uuid4()}"
    spec = load_rig(REFERENCE_RIG).with_bus(interface="virtual", channel=channel, options={})
    emulator = build_emulated_rig(spec, bus=can.Bus(interface="virtual", channel=channel))
    emulator.start()
    try:
        host_bus = can.Bus(interface="virtual", channel=channel)
        rig = await Rig.open(spec, bus=host_bus)
        drives = [emulator.node("gripper"), emulator.node("table")]
        try:
            await rig.bring_up(presence_timeout_s=SAFETY_S)
            expected = {spec.master.node_id: spec.node("gripper").consumer_heartbeat_ms / 1000.0}
            assert all(d.heartbeat_consumer.watched == expected for d in drives)
            await wait_for(lambda: all(d.heartbeat_consumer.heard.get(spec.master.node_id) for d in drives),
                           "the host's heartbeat at the drives")
        finally:
            await rig.close()
            host_bus.shutdown()
        assert all(d.heartbeat_consumer.watched == {} for d in drives)
        time.sleep(3 * spec.node("gripper").consumer_heartbeat_ms / 1000.0)   # past any deadline
        assert [e for d in drives for e in d.heartbeat_consumer.events] == []
    finally:
        emulator.stop()
        emulator.bus.shutdown()
