"""EMCY and bus-error events end to end: a rogue node on the emulated bus misbehaves, and
hand-daemon must say so on events/<kind> and do the safe thing.

Real parts only: `hand-daemon --sim` as a process (its hand-sim child on a udp_multicast
port the test chooses with --sim-port), a real Mosquitto, an independent `mosquitto_sub`
on events/#, and in this process a python-can udp_multicast bus on the same port: the
"rogue node" that sends what a faulty node or wire would, and a wire monitor that sees
the drive's own EMCY frames (a udp_multicast sender also hears itself, so frames are told
apart by COB-ID).

- A wrong-DLC RPDO to the gripper (RPDO1 is COB-ID 0x200 + node 1, 7 bytes: controlword,
  mode, target velocity; rigs/reference.toml, servo_amp.eds 0x1400/0x1600): the emulated
  drive answers EMCY 0x8210 (PDO length, a warning: it ignores the frame and goes on), and
  EMCY 0x0000 on the next good RPDO. The host latches any non-zero EMCY as a fault: the rig
  goes to fault, the jog stops, every drive is quick-stopped, and the latch outlives the
  drive's error reset until the operator sends reset.
- SocketCAN error frames (udp_multicast carries ``is_error_frame`` and the error class in
  the arbitration id: python-can's msgpack packing keeps both): published as bus_error with
  the decoded kinds; error passive and protocol violations are reported only, a bus off
  faults the rig.
- The drive watchdog (EMCY 0x8250): a daemon stalled (SIGSTOP) for less than the emulated
  rig's relaxed watchdog does not trip it; a longer stall does (the positive control).
"""

from __future__ import annotations

import asyncio
import json
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from daemon_fixtures import REFERENCE_RIG, Api, DaemonProcess, broker  # noqa: F401 - broker is a fixture
from daemon_fixtures import wait_until as wait_for
from handbus.daemon.api import schema
from handbus.daemon.api.topics import EVENT_KINDS
from handbus.bus.config import free_udp_port
from handbus.rig_file import load_rig
from mosquitto import Mosquitto

GRIPPER_NODE = 1
GRIPPER_RPDO1 = 0x200 + GRIPPER_NODE          # RPDO1 COB-ID of node 1 (servo_amp.eds 0x1400 sub 1)
GRIPPER_RPDO1_DLC = 7                         # 0x6040 u16 + 0x6060 i8 + 0x60FF i32 (0x1600)
GRIPPER_EMCY = 0x080 + GRIPPER_NODE
STOPPED_STATES = ("QUICK_STOP_ACTIVE", "SWITCH_ON_DISABLED")

# linux/can/error.h error classes (the arbitration id of an error frame) and data bytes.
CAN_ERR_CRTL, CAN_ERR_PROT, CAN_ERR_BUSOFF, CAN_ERR_BUSERROR, CAN_ERR_CNT = 0x004, 0x008, 0x040, 0x080, 0x200
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_PROT_STUFF, CAN_ERR_PROT_LOC_DATA = 0x04, 0x0A


# -- the parts ---------------------------------------------------------------------------
class EventLog:
    """`mosquitto_sub -v` on events/# and status: every message in arrival order."""

    def __init__(self, broker: Mosquitto, rig: str, path: Path):
        self.path = path
        self._out = open(path, "w")
        self.proc = subprocess.Popen(["mosquitto_sub", *broker.auth("viewer"), "-t", f"handbus/v1/{rig}/events/#",
                                      "-t", f"handbus/v1/{rig}/status", "-v"], stdout=self._out,
                                     stderr=subprocess.STDOUT, text=True)
        self.prefix = f"handbus/v1/{rig}/"

    def messages(self) -> list[tuple[str, dict]]:
        """(topic below the rig, payload) of every complete line so far."""
        got = []
        for line in self.path.read_text().splitlines():
            topic, _, body = line.partition(" ")
            try:
                got.append((topic.removeprefix(self.prefix), json.loads(body)))
            except json.JSONDecodeError:
                pass   # a line still being written
        return got

    def events(self, kind: str, **match) -> list[dict]:
        return [m for t, m in self.messages() if t == f"events/{kind}" and all(m.get(k) == v for k, v in match.items())]

    def status(self, state: str | None = None) -> dict | None:
        """The last status message (None if there is none, or if it is not in ``state``)."""
        last = next((m for t, m in reversed(self.messages()) if t == "status"), None)
        return last if last is not None and state in (None, last["state"]) else None

    def states(self) -> list[tuple[str, str]]:
        return [(m["old"], m["new"]) for m in self.events("state")]

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(10)
        self._out.close()


class RogueNode:
    """A python-can udp_multicast bus on the daemon's emulated bus: sends what it is told and
    keeps every EMCY frame it hears, as (code, error register)."""

    def __init__(self, port: int):
        channel = load_rig(REFERENCE_RIG).bus["channel"]
        self.bus = can.Bus(interface="udp_multicast", channel=channel, port=port)
        self.emcy: list[tuple[int, int, int]] = []       # (COB-ID, code, register)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._listen, name="rogue-node", daemon=True)
        self._thread.start()

    def _listen(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.1)
            if msg is None or msg.is_error_frame or not 0x081 <= msg.arbitration_id <= 0x0FF or len(msg.data) != 8:
                continue
            code, register = struct.unpack_from("<HB", bytes(msg.data))   # CiA 301 7.2.7.3.1
            self.emcy.append((msg.arbitration_id, code, register))

    def send(self, msg: can.Message) -> None:
        self.bus.send(msg)

    def emcy_codes(self, cob_id: int) -> list[int]:
        return [code for cid, code, _ in list(self.emcy) if cid == cob_id]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.bus.shutdown()


class Rig:
    """One daemon on a bus port of our own, its event log, the rogue node and an API client."""

    def __init__(self, broker: Mosquitto, rig: str, tmp_path: Path):
        self.port = free_udp_port()
        self.daemon = DaemonProcess(broker, rig, tmp_path, "--sim-port", str(self.port))
        self.log = EventLog(broker, rig, tmp_path / f"events-{rig}.txt")
        self.rogue = RogueNode(self.port)

    def close(self) -> int:
        try:
            return self.daemon.terminate()
        finally:
            self.rogue.close()
            self.log.close()


@pytest.fixture
def make_rig(broker, tmp_path):   # noqa: F811 - the module's broker fixture
    made: list[Rig] = []

    def make(rig_id: str) -> Rig:
        rig = Rig(broker, rig_id, tmp_path)
        made.append(rig)
        rig.daemon.wait_ready()
        return rig

    yield make
    for rig in made:
        code = rig.close()
        assert code == 0, f"hand-daemon exit code {code}:\n{rig.daemon.log()}"
        # Every event the test provoked (and all the others) is a well-formed API event.
        for topic, message in rig.log.messages():
            if topic.startswith("events/"):
                schema.validate(message, schema.EVENT)
                assert topic == f"events/{message['kind']}" and message["kind"] in EVENT_KINDS, (topic, message)




async def arm_and_jog(api: Api, rig: Rig, velocity: float = 20.0) -> None:
    """Armed, gripper enabled and jogging at ``velocity``: seen moving in telemetry."""
    await api.ok("arm")
    await wait_for(lambda: ("ready", "armed") in rig.log.states(), "the armed state event (events/# subscribed)")
    await api.ok("enable", {"device": "gripper"})
    await api.ok("jog", {"axis": "gripper", "velocity": velocity, "hold_s": 2.0})
    await api.wait_for(lambda: api.telemetry("gripper") and (api.telemetry("gripper")[-1]["velocity"] or 0) > 10,
                       what="the gripper moving")


async def assert_gripper_stops(api: Api) -> None:
    """Quick-stopped: the ramp down, then (the reference drive's quick-stop option) the power
    stage off, and the axis no longer driven."""
    await api.wait_for(lambda: api.telemetry("gripper")[-1]["state"] in STOPPED_STATES, what="gripper quick-stopped")
    await api.wait_for(lambda: api.telemetry("gripper")[-1]["state"] == "SWITCH_ON_DISABLED",
                       what="quick stop complete (power stage off)")
    first = api.telemetry("gripper")[-1]
    # Half a second of rig time (SYNCs sent): on a loaded machine that is longer in wall time.
    last = await api.wait_for(lambda: api.telemetry("gripper")[-1]["t"] >= first["t"] + 0.5
                              and api.telemetry("gripper")[-1], what="0.5 s more of gripper telemetry")
    assert last["state"] == "SWITCH_ON_DISABLED" and last["current"] == 0.0, last
    # Unpowered it may coast a little; the jog left running would have turned it 10 rad or
    # more in this half second (at least that much wall time) at 20 rad/s.
    assert abs(last["position"] - first["position"]) < 2.0, (first, last)


async def reset(api: Api, *, heartbeats_returning: bool = False) -> None:
    """reset -> ready. ``heartbeats_returning``: the nodes' heartbeats are only coming back,
    so reset is refused ("heartbeat still lost") until they have: retry as the refusal says."""
    deadline = time.monotonic() + 10.0
    while True:
        reply = await api.request("reset")
        if reply["ok"] or not heartbeats_returning or time.monotonic() > deadline:
            break
        assert reply["error"]["code"] == "device_fault" and "heartbeat still lost" in reply["error"]["message"], reply
        await asyncio.sleep(0.2)
    assert reply["ok"] and reply["result"]["state"] == "ready", reply


async def assert_reset_and_usable(api: Api, rig: Rig, *, heartbeats_returning: bool = False) -> None:
    """reset -> ready, then the gripper can be enabled and jogged again."""
    await reset(api, heartbeats_returning=heartbeats_returning)
    info = await api.ok("info")
    assert all(node["fault"] is None for node in info["nodes"]), info["nodes"]
    assert (await api.ok("arm"))["state"] == "armed"
    await api.ok("enable", {"device": "gripper"})
    seen = len(api.telemetry("gripper"))
    start = api.telemetry("gripper")[-1]["position"]
    await api.ok("jog", {"axis": "gripper", "velocity": -20.0, "hold_s": 1.0})     # opening: nothing in the way
    await api.wait_for(lambda: any((m["velocity"] or 0) < -10 or m["position"] < start - 1.0
                                   for m in api.telemetry("gripper")[seen:]),
                       timeout_s=40, what="moving again after reset")


def test_sim_port_is_refused_without_sim_and_out_of_range():
    for argv, says in ((["--sim-port", "43200"], "only with --sim"), (["--sim", "--sim-port", "70000"], "1..65535")):
        out = subprocess.run([sys.executable, "-m", "handbus.daemon.main", "--rig", str(REFERENCE_RIG), *argv],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 2 and says in out.stderr, (argv, out.returncode, out.stderr)


# -- EMCY --------------------------------------------------------------------------------
async def test_wrong_dlc_rpdo_emcy_faults_the_rig_stops_the_jog_and_stays_latched_until_reset(make_rig):
    rig = make_rig("be1")
    async with Api(rig.daemon.broker, "be1") as api:
        await api.subscribe("telemetry/gripper")
        await arm_and_jog(api, rig)
        bad = can.Message(arbitration_id=GRIPPER_RPDO1, data=b"\x0f\x00\x09", is_extended_id=False)
        assert len(bad.data) != GRIPPER_RPDO1_DLC
        rig.rogue.send(bad)

        # On the wire: the drive's PDO-length EMCY, then its error reset once the next good
        # RPDO1 came (the jog's next command or the daemon's quick stop).
        await wait_for(lambda: rig.rogue.emcy_codes(GRIPPER_EMCY)[-2:] == [0x8210, 0x0000],
                       "EMCY 0x8210 then 0x0000 from node 1 on the bus")
        # On MQTT: the decoded EMCY, then the fault it causes, then the error reset.
        emcy = (await wait_for(lambda: rig.log.events("emcy", code="0x8210"), "emcy event 0x8210"))[0]
        assert emcy["device"] == "gripper"
        assert emcy["register"] == 0x11          # generic + communication (CiA 301 table 48)
        assert "0x8210" in emcy["description"] and "PDO_LENGTH" in emcy["description"]
        fault = (await wait_for(lambda: rig.log.events("fault", device="gripper"), "fault event"))[0]
        assert "EMCY 0x8210" in fault["reason"]
        reset_emcy = (await wait_for(lambda: rig.log.events("emcy", code="0x0000"), "error-reset emcy event"))[0]
        assert reset_emcy["device"] == "gripper" and reset_emcy["register"] == 0
        order = [(t, m.get("code")) for t, m in rig.log.messages() if t in ("events/emcy", "events/fault")]
        assert order[:3] == [("events/emcy", "0x8210"), ("events/fault", None), ("events/emcy", "0x0000")], order
        assert emcy["t"] <= fault["t"] <= reset_emcy["t"]

        # The rig: fault (from running), the jog gone, the gripper quick-stopped.
        await wait_for(lambda: ("running", "fault") in rig.log.states(), "state event running -> fault")
        status = await wait_for(lambda: rig.log.status("fault"), "retained status fault")
        assert status["state"] == "fault" and "EMCY 0x8210" in status["reason"] and status["active"] == [], status
        await assert_gripper_stops(api)

        # The drive cleared its warning, the host keeps the fault latched: nothing moves
        # until the operator resets.
        info = await api.ok("info")
        assert info["state"] == "fault"
        gripper = next(n for n in info["nodes"] if n["name"] == "gripper")
        assert gripper["fault"] and "0x8210" in gripper["fault"], gripper
        for command, params in (("jog", {"axis": "gripper", "velocity": 20.0}), ("enable", {"device": "gripper"}),
                                ("grasp", {})):
            reply = await api.request(command, params)
            assert not reply["ok"] and reply["error"]["code"] == "not_armed", (command, reply)
            assert "reset" in reply["error"]["message"]
        reply = await api.request("arm")
        assert not reply["ok"] and reply["error"]["code"] == "wrong_state", reply

        await assert_reset_and_usable(api, rig)
        assert ("fault", "ready") in rig.log.states()
        assert len(rig.log.events("emcy", code="0x8210")) == 1, "one bad frame, one EMCY (no repeats)"


# -- bus errors ---------------------------------------------------------------------------
async def test_error_frames_are_published_decoded_and_only_bus_off_faults_the_rig(make_rig):
    rig = make_rig("be2")
    async with Api(rig.daemon.broker, "be2") as api:
        await api.subscribe("telemetry/gripper")
        await api.subscribe("telemetry/bus")
        await arm_and_jog(api, rig)

        # Error passive (TX error counter 130) and a stuff error in the data field: reported.
        rig.rogue.send(can.Message(arbitration_id=CAN_ERR_CRTL | CAN_ERR_CNT, is_error_frame=True,
                                   data=bytes([0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 130, 5])))
        rig.rogue.send(can.Message(arbitration_id=CAN_ERR_PROT | CAN_ERR_BUSERROR, is_error_frame=True,
                                   data=bytes([0, 0, CAN_ERR_PROT_STUFF, CAN_ERR_PROT_LOC_DATA, 0, 0, 0, 0])))
        passive = (await wait_for(lambda: rig.log.events("bus_error", kinds=["error_passive"]), "error_passive"))[0]
        assert "tec=130 rec=5" in passive["description"] and "TX_PASSIVE" in passive["description"], passive
        stuff = (await wait_for(lambda: rig.log.events("bus_error", kinds=["bus_error", "protocol_violation"]),
                                "protocol violation"))[0]
        assert "STUFF" in stuff["description"] and "DATA" in stuff["description"], stuff
        # Reported only: the jog is still there to renew (its 2 s hold has not run out), the
        # gripper still turning, no fault.
        assert (await api.ok("jog", {"axis": "gripper", "velocity": 20.0, "hold_s": 2.0}))["renewed"]
        status = rig.log.status()
        assert status["state"] == "running" and status["active"] == ["jog:gripper"], status
        assert (api.telemetry("gripper")[-1]["velocity"] or 0) > 10
        assert not rig.log.events("fault")
        # The 1 Hz bus telemetry counts them by kind.
        await api.wait_for(lambda: api.telemetry("bus") and api.telemetry("bus")[-1]["errors"].get("error_passive") == 1
                           and api.telemetry("bus")[-1]["errors"].get("protocol_violation") == 1,
                           what="error counts in telemetry/bus")

        # Bus off: the rig faults and every axis stops.
        assert (await api.ok("jog", {"axis": "gripper", "velocity": 20.0, "hold_s": 2.0}))["renewed"]
        assert not rig.log.events("fault")
        rig.rogue.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, data=bytes(8)))
        await wait_for(lambda: rig.log.events("bus_error", kinds=["bus_off"]), "bus_off event")
        fault = (await wait_for(lambda: rig.log.events("fault", device="bus"), "bus fault event"))[0]
        assert "bus off" in fault["reason"] and "reset" in fault["reason"]
        await wait_for(lambda: ("running", "fault") in rig.log.states(), "state event running -> fault")
        status = await wait_for(lambda: rig.log.status("fault"), "retained status fault")
        assert status["state"] == "fault" and "bus off" in status["reason"] and status["active"] == [], status
        await assert_gripper_stops(api)
        reply = await api.request("jog", {"axis": "gripper", "velocity": 20.0})
        assert not reply["ok"] and reply["error"]["code"] == "not_armed", reply
        # The emulated nodes ignore error frames: no EMCY from any of them.
        assert not rig.log.events("emcy") and not rig.rogue.emcy, rig.rogue.emcy

        await assert_reset_and_usable(api, rig)


# -- drive watchdog (bonus) ---------------------------------------------------------------
async def test_a_short_daemon_stall_does_not_trip_the_drive_watchdog_a_long_one_does(make_rig):
    """The emulated rig relaxes the drive watchdog to SIM_WATCHDOG_MS (2 s; the rig file says
    500 ms): a 0.8 s stall of the daemon (no SYNC, no RPDO) must not trip it, a 3.5 s one must
    (EMCY 0x8250 on the wire), which shows the watchdog was armed all along; the daemon then
    faults (lost heartbeats) and comes back with reset. The drive's watch on the host's
    heartbeat (0x1016, relaxed to the same 2 s) ends at the same moment: whichever the drive
    sees first stops it (EMCY 0x8130 instead), and either is the drive stopping itself."""
    rig = make_rig("be3")
    async with Api(rig.daemon.broker, "be3") as api:
        await api.subscribe("telemetry/gripper")
        await api.ok("arm")
        await enable_gripper(api)

        stall(rig.daemon, 0.8)
        seq = api.telemetry("gripper")[-1]["seq"]
        await api.wait_for(lambda: api.telemetry("gripper")[-1]["seq"] > seq + 50, what="telemetry after the stall")
        await asyncio.sleep(0.5)
        # The watchdog is on the drive's wall clock: it counted the whole stall, and 0.8 s is
        # more than the rig file's 500 ms but less than the emulated rig's 2 s.
        assert not {0x8250, 0x8130} & set(rig.rogue.emcy_codes(GRIPPER_EMCY)), rig.rogue.emcy
        assert not rig.log.events("emcy")
        # A daemon starved of CPU (a loaded test machine) may add enough lag to the stall to
        # miss its own 2 s heartbeat timeout: that fault is safe and not the watchdog's; clear
        # it for the second half. Any other fault is a failure.
        faults = rig.log.events("fault")
        assert all("heartbeat lost" in f["reason"] for f in faults), faults
        if faults:
            await reset(api, heartbeats_returning=True)
            await api.ok("arm")
            await enable_gripper(api)
        assert (await api.ok("info"))["state"] == "armed"

        armed_to_fault = rig.log.states().count(("armed", "fault"))
        stall(rig.daemon, 3.5)
        # The drive stopped itself: watchdog EMCY on the wire, power stage off.
        await wait_for(lambda: {0x8250, 0x8130} & set(rig.rogue.emcy_codes(GRIPPER_EMCY)),
                       "EMCY 0x8250 (watchdog) or 0x8130 (host heartbeat lost) after a long stall")
        await api.wait_for(lambda: api.telemetry("gripper")[-1]["state"] == "SWITCH_ON_DISABLED",
                           what="gripper stopped by its watchdog or heartbeat consumer")
        # The daemon, frozen meanwhile, may have lost that EMCY (its socket buffer overflows
        # within a fraction of a second of such a stall) and may or may not time out the
        # heartbeats (frames buffered from the stall's start can refresh them on waking).
        # Either way it must not take the gripper for enabled: a fault that needs reset (lost
        # heartbeats, the EMCY, or the drive seen leaving OPERATION_ENABLED on its own when the
        # EMCY was lost), or a jog refused because the drive is not enabled.
        await asyncio.sleep(2.0)
        if rig.log.states().count(("armed", "fault")) > armed_to_fault:
            reasons = [f["reason"] for f in rig.log.events("fault")]
            assert any("heartbeat lost" in r or "0x8250" in r or "0x8130" in r or "left OPERATION_ENABLED on its own" in r
                       for r in reasons), reasons
            await assert_reset_and_usable(api, rig, heartbeats_returning=True)
        else:
            reply = await api.request("jog", {"axis": "gripper", "velocity": 20.0})
            assert not reply["ok"] and reply["error"]["code"] in ("wrong_state", "device_fault"), reply
            assert "SWITCH_ON_DISABLED" in reply["error"]["message"] or "fault" in reply["error"]["message"], reply


async def enable_gripper(api: Api) -> None:
    await api.ok("enable", {"device": "gripper"})    # the watchdog counts while operation enabled
    await api.wait_for(lambda: api.telemetry("gripper") and api.telemetry("gripper")[-1]["state"]
                       == "OPERATION_ENABLED", what="gripper enabled")


def stall(daemon: DaemonProcess, seconds: float) -> None:
    """Freeze the daemon (SIGSTOP) for ``seconds``: no SYNC and no RPDO reach the drives."""
    daemon.proc.send_signal(signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        daemon.proc.send_signal(signal.SIGCONT)
