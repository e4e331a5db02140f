"""NMT master (CiA 301 7.2.8): one frame on 0x000 moves one node, or all, between states."""

from __future__ import annotations

import can

from handbus.protocol.cob_id import NMT_ID
from handbus.protocol.nmt import NmtCommand, encode_nmt


class NmtMaster:
    """Sends NMT commands through the frame pump. ``node_id=0`` addresses every node."""

    def __init__(self, pump):
        self._pump = pump
        self.sent = 0

    def send(self, command: NmtCommand | int, node_id: int = 0) -> bool:
        """Queue one NMT command; False if the pump could not queue it (bus congested)."""
        data = encode_nmt(NmtCommand(command), node_id)
        ok = self._pump.send(can.Message(arbitration_id=NMT_ID, data=data, is_extended_id=False))
        if ok:
            self.sent += 1
        return ok

    def start(self, node_id: int = 0) -> bool:
        """-> OPERATIONAL: PDOs, F/T samples and tactile images start flowing."""
        return self.send(NmtCommand.START, node_id)

    def stop(self, node_id: int = 0) -> bool:
        return self.send(NmtCommand.STOP, node_id)

    def enter_pre_operational(self, node_id: int = 0) -> bool:
        return self.send(NmtCommand.ENTER_PRE_OPERATIONAL, node_id)

    def reset_node(self, node_id: int = 0) -> bool:
        """Application reset: the node loses its configuration and sends a boot-up heartbeat."""
        return self.send(NmtCommand.RESET_NODE, node_id)

    def reset_communication(self, node_id: int = 0) -> bool:
        return self.send(NmtCommand.RESET_COMMUNICATION, node_id)
