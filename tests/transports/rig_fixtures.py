"""Bring up the reference rig over a chosen transport, emulator on the far side of the wire.

- virtual: emulator in this process (its own threads), one python-can virtual channel.
- udp_multicast: `hand-sim` in a separate process, a free UDP port isolates the bus.
- slcan: emulated USB-CAN adapter on a pty (handbus.firmware_sim.slcan_adapter), host on the pty slave.
- socketcan: vcan0 (only inside the QEMU guest, see scripts/vcan-guest.sh).
"""

from __future__ import annotations

import contextlib
import os
import uuid
from pathlib import Path

import can

from handbus.rig_file import load_rig
from handbus.bus.config import free_udp_port
from hand_sim_process import start_hand_sim, stop_process  # noqa: F401 (re-exported)

ROOT = Path(__file__).resolve().parents[2]
REFERENCE_RIG = ROOT / "rigs" / "reference.toml"


def relaxed_timers(spec):
    """The QEMU guest runs under TCG emulation, many times slower than the host, with the
    emulator and the host sharing one interpreter: give the communication timers (heartbeat
    consumer, firmware watchdog) room, so the tests check protocol behaviour, not the
    guest's speed."""
    return spec.with_comm_timeouts(heartbeat_timeout_s=10.0, watchdog_ms=10000)


@contextlib.contextmanager
def emulated_reference_rig(transport: str, rig_path: Path = REFERENCE_RIG, **world_overrides):
    """Yields (spec for the host, host bus or None, emulator NodeHost or None)."""
    spec = load_rig(rig_path)
    if transport == "virtual":
        from handbus.firmware_sim.assembly import build_emulated_rig, build_world
        channel = f"test-{uuid.uuid4()}"
        spec = spec.with_bus(interface="virtual", channel=channel, options={})
        host = build_emulated_rig(spec, bus=can.Bus(interface="virtual", channel=channel),
                                  world=build_world(spec, **world_overrides))
        host.start()
        try:
            yield spec, can.Bus(interface="virtual", channel=channel), host
        finally:
            host.stop()
            host.bus.shutdown()
    elif transport == "udp_multicast":
        port = free_udp_port()
        extra = ["--interface", "udp_multicast", "--port", str(port)]
        for key, flag in (("object_mass", "--object-mass"), ("object_friction", "--object-friction")):
            if key in world_overrides:
                extra += [flag, str(world_overrides[key])]
        proc = start_hand_sim(rig_path, *extra)
        try:
            yield spec.with_bus(interface="udp_multicast", options={"port": port}), None, None
        finally:
            stop_process(proc)
    elif transport == "slcan":
        from handbus.firmware_sim.assembly import build_emulated_rig, build_world
        from handbus.firmware_sim.slcan_adapter import SlcanAdapterBus, open_pty
        master, slave = open_pty()
        spec = spec.with_bus(interface="slcan", channel=slave, options={"sleep_after_open": 0})
        host = build_emulated_rig(spec, bus=SlcanAdapterBus(master), world=build_world(spec, **world_overrides))
        with _running(host):
            yield spec, None, host
    elif transport == "socketcan":
        from handbus.firmware_sim.assembly import build_emulated_rig, build_world
        channel = os.environ.get("HANDBUS_VCAN", "vcan0")
        spec = relaxed_timers(spec.with_bus(interface="socketcan", channel=channel, options={}))
        host = build_emulated_rig(spec, bus=can.Bus(interface="socketcan", channel=channel),
                                  world=build_world(spec, **world_overrides))
        with _running(host):
            yield spec, None, host
    else:
        raise ValueError(transport)


@contextlib.contextmanager
def _running(host):
    """An emulator in this process, started, then stopped with its bus shut down."""
    host.start()
    try:
        yield host
    finally:
        host.stop()
        host.bus.shutdown()
