"""A second emulator on the same bus is noticed and said (issue 13): a node id that answers
twice. Three places: hand-sim at start (it asks the bus before it answers for an id), the
driver's scan (`handctl scan --direct`), and the rig's bring-up.

A hand-sim process runs on a private udp_multicast port; the second emulator for the scan and
the bring-up is the same emulated rig built in this process (no start-up check there: it
stands for a second hand-sim that started at the same moment, or a real node set to the same
id)."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import threading

import pytest

from handbus.bus.config import free_udp_port
from handbus.bus import BusConfig, open_bus
from handbus.devices.rig import Rig
from handbus.errors import HandbusError
from handbus.firmware_sim.assembly import build_emulated_rig, build_world
from handbus.rig_file import load_rig

from tools_fixtures import REFERENCE_RIG, handctl, start_hand_sim, stop_process


@pytest.fixture(scope="module")
def port():
    return free_udp_port()


@pytest.fixture(scope="module")
def first_sim(port):
    proc = start_hand_sim(REFERENCE_RIG, port)
    try:
        yield port
    finally:
        stop_process(proc)


@pytest.fixture
def second_emulator(first_sim):
    """The reference rig emulated once more, in this process, on the first one's bus."""
    spec = load_rig(REFERENCE_RIG).with_bus(options={"port": first_sim})
    bus = open_bus(BusConfig.resolve(spec.bus, source="test"))
    host = build_emulated_rig(spec, bus=bus, world=build_world(spec))
    thread = threading.Thread(target=host.run_forever, daemon=True)
    thread.start()
    try:
        yield spec
    finally:
        host.stop_event.set()
        thread.join(10)
        bus.shutdown()


def test_a_second_hand_sim_on_the_same_port_refuses_to_start_and_says_why(first_sim):
    second = subprocess.run([sys.executable, "-m", "handbus.firmware_sim.cli", "--rig", str(REFERENCE_RIG),
                             "--port", str(first_sim), "--duration", "5"], capture_output=True, text=True, timeout=120)
    assert second.returncode == 1, second.stdout + second.stderr
    assert "ready" not in second.stdout
    assert f"port {first_sim} already answers for this rig's node ids: node 1 (gripper)" in second.stderr
    assert "Another hand-sim" in second.stderr and "--port N" in second.stderr


def test_a_hand_sim_alone_on_its_port_starts(first_sim):
    """The check does not refuse a free bus (the first one started, and so does this one)."""
    alone = subprocess.run([sys.executable, "-m", "handbus.firmware_sim.cli", "--rig", str(REFERENCE_RIG),
                            "--port", str(free_udp_port()), "--duration", "1"], capture_output=True, text=True,
                           timeout=120)
    assert alone.returncode == 0 and "ready" in alone.stdout, alone.stderr


def test_scan_says_which_node_ids_answer_twice(second_emulator, first_sim, tmp_path):
    res = handctl("scan", "--direct", "--rig", str(REFERENCE_RIG), "--port", str(first_sim), lock_dir=tmp_path)
    assert res.returncode == 1, res.stdout + res.stderr
    assert "ANSWERED TWICE: two nodes with this id" in res.stdout, res.stdout
    assert "node 1 answered" in res.stdout and "two nodes with id 1 are on this bus" in res.stdout, res.stdout
    assert "vendor 0x" not in res.stdout.split("\n")[1], res.stdout     # no garbled identity shown for node 1


def test_bring_up_refuses_a_doubled_node_id(second_emulator):
    async def bring_up():
        rig = await Rig.open(second_emulator)
        try:
            await rig.bring_up(presence_timeout_s=20)
        finally:
            await rig.close()

    with pytest.raises(HandbusError, match=r"answered .* twice: two nodes with id \d are on this bus"):
        asyncio.run(bring_up())
