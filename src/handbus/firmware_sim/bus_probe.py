"""Before hand-sim answers for a node id, ask the bus whether something already does.

Two emulators on one bus (a second `hand-sim` on the same udp_multicast port, or one on the
real rig's CAN) both printed `ready`; every SDO request then got two answers and `handctl
scan` showed identities garbled by the second answer landing on the next request. So at
start, before any node of ours exists, hand-sim asks each node id it is about to emulate
who it is (an SDO read of the identity object 0x1018:01 for a CiA 402 drive, READ_SERIAL on
the command channel of an F/T board or a tactile array) and listens a moment: any answer,
or any heartbeat of such an id, means the id is taken. Harmless on a real bus: both are
reads.
"""

from __future__ import annotations

import time

import can

from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.ft_board import FtCommand, encode_command
from handbus.protocol.od_index import IDENTITY
from handbus.protocol.sdo import encode_read

#: How long to listen for answers: an emulator answers within a millisecond or two, a real
#: node's SDO server within a few; heartbeats (1 s producers) are a bonus, not relied on.
LISTEN_S = 0.3

_COMMAND = {"ft_board": (Function.FT_COMMAND, Function.FT_RESPONSE),
            "tactile_array": (Function.TACTILE_COMMAND, Function.TACTILE_RESPONSE)}


def _request(kind: str, node_id: int) -> tuple[can.Message, int]:
    """The identity question for a node of ``kind`` and the identifier its answer comes on."""
    if kind in _COMMAND:
        command, response = _COMMAND[kind]
        return (can.Message(arbitration_id=cob_id(command, node_id), is_extended_id=False,
                            data=encode_command(FtCommand.READ_SERIAL)), cob_id(response, node_id))
    return (can.Message(arbitration_id=cob_id(Function.SDO_REQUEST, node_id), is_extended_id=False,
                        data=encode_read(IDENTITY, 1)), cob_id(Function.SDO_RESPONSE, node_id))


def taken_node_ids(bus: can.BusABC, nodes, listen_s: float = LISTEN_S) -> dict[int, str]:
    """{node id: what answered} for the rig-file ``nodes`` (NodeSpec) something on ``bus``
    already answers for; empty when the ids are free."""
    answers: dict[int, int] = {}         # answer identifier -> node id
    heartbeats: dict[int, int] = {}
    for node in nodes:
        request, answer_id = _request(node.kind, node.node_id)
        answers[answer_id] = node.node_id
        heartbeats[cob_id(Function.HEARTBEAT, node.node_id)] = node.node_id
        try:
            bus.send(request)
        except can.CanError:
            pass          # a bus that cannot send cannot be probed; hand-sim's own sends will say so
    taken: dict[int, str] = {}
    deadline = time.monotonic() + listen_s
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is None or msg.is_extended_id:
            continue
        if msg.arbitration_id in answers:
            taken[answers[msg.arbitration_id]] = "answered its identity request"
        elif msg.arbitration_id in heartbeats:
            taken.setdefault(heartbeats[msg.arbitration_id], "sends heartbeats")
    return taken


def taken_message(taken: dict[int, str], nodes, bus_text: str) -> str:
    names = {n.node_id: n.name for n in nodes}
    which = ", ".join(f"node {i} ({names.get(i, '?')}) {why}" for i, why in sorted(taken.items()))
    return (f"something on {bus_text} already answers for this rig's node ids: {which}. Another hand-sim "
            f"(or the real rig) is on this bus, and two nodes with one id garble every answer. Stop the "
            f"other one, or put this one on its own bus (--port N for udp_multicast)")
