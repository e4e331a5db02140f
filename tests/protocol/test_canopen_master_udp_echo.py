"""A third-party CANopen master (the `canopen` package) on udp_multicast: the transport hands
every sender its own frames back, canopen takes an echoed RPDO as a received one and
overwrites the map's data with it, so a controlword set after a transmit is reverted to the
one sent before, and the next transmit sends the stale value (the master "stops sending its
controlword"). docs/protocol.md gives the two-line workaround this test checks: take the
RPDO maps off the network's receive side (issue 13)."""

from __future__ import annotations

import time
from pathlib import Path

import canopen

from handbus.bus.config import free_udp_port
from handbus.protocol import definition_path

GROUP = "239.74.163.2"


def _master(port: int):
    network = canopen.Network()
    network.connect(interface="udp_multicast", channel=GROUP, port=port)
    node = canopen.RemoteNode(1, canopen.import_od(str(definition_path("servo_amp.eds")), 1))
    network.add_node(node)
    node.rpdo.read(from_od=True)          # the EDS's default mapping (RPDO1: controlword, mode, velocity)
    return network, node


def _controlword_after_an_echo(network, node) -> int:
    """Send a controlword, set the next one, and let the first frame's echo be dispatched
    after that: holding the map's receive lock meanwhile makes deterministic what a loaded
    machine (canopen's receive thread running late) does now and then."""
    rpdo = node.rpdo[1]
    with rpdo.receive_condition:
        rpdo["Controlword"].raw = 0x06     # shutdown, sent
        rpdo.transmit()
        time.sleep(0.1)                    # its echo is back, waiting for the map
        rpdo["Controlword"].raw = 0x0F     # enable operation, to go out with the next transmit
    time.sleep(0.3)                        # the echo is applied now (without the workaround)
    return rpdo["Controlword"].raw


def test_without_the_workaround_the_echo_reverts_the_controlword():
    network, node = _master(free_udp_port())
    try:
        assert _controlword_after_an_echo(network, node) == 0x06, "udp_multicast no longer echoes: update the docs"
    finally:
        network.disconnect()


def test_the_documented_workaround_keeps_it():
    network, node = _master(free_udp_port())
    try:
        # docs/protocol.md, "A third-party CANopen master on udp_multicast":
        for rpdo in node.rpdo.map.values():
            network.unsubscribe(rpdo.cob_id, rpdo.on_message)
        assert _controlword_after_an_echo(network, node) == 0x0F
    finally:
        network.disconnect()


def test_the_docs_give_the_workaround_as_tested():
    docs = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"
    assert "for rpdo in node.rpdo.map.values():\n    network.unsubscribe(rpdo.cob_id, rpdo.on_message)" \
        in docs.read_text()
