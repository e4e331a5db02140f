"""Base of the custom nodes (F/T board, tactile array): the command/response channel they share.

Both speak the same command frame layout (docs/protocol.md "F/T amp board"): a command on
``command function + id`` is answered on ``response function + id`` with the command, a
result code, the argument and a u32 value. This class routes the frames, gates them on the
NMT state, counts what it cannot use, and sends the answer; subclasses only say what a
command does, in ``_execute``.
"""

from __future__ import annotations

import logging

import can

from handbus.errors import ProtocolError
from handbus.protocol import ft_board as command_wire
from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.ft_board import FtResult
from handbus.protocol.nmt import NmtState

from handbus.firmware_sim.node import EmulatedNode

log = logging.getLogger(__name__)

#: NMT states in which a node answers commands (CiA 301: STOPPED serves NMT/heartbeat only).
COMMAND_STATES = (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL)


class CommandNode(EmulatedNode):
    kind = "node"  # for error messages: "F/T board", "tactile array"

    def __init__(self, name: str, node_id: int, serial: int, *, command: Function, response: Function,
                 heartbeat_ms: int = 100):
        super().__init__(name, node_id, heartbeat_ms=heartbeat_ms)
        if not 0 <= serial < 2**32:
            raise ValueError(f"{self.kind} {name!r}: serial {serial} does not fit the u32 READ_SERIAL value")
        self.serial = serial
        self.ignored_commands = 0
        self._command_id = cob_id(command, node_id)
        self._response_id = cob_id(response, node_id)

    def rx_ids(self):
        return (*super().rx_ids(), self._command_id)

    def on_frame(self, msg: can.Message, wall_time: float) -> None:
        if not self.alive:
            return
        if msg.arbitration_id == self._command_id:
            self._on_command(bytes(msg.data))
        else:
            super().on_frame(msg, wall_time)

    def _on_command(self, data: bytes) -> None:
        if self.nmt_state not in COMMAND_STATES:
            self.ignored_commands += 1
            return
        try:
            frame = command_wire.decode_command(data)
        except ProtocolError as exc:  # wrong DLC: count it and carry on, a node never crashes on a frame
            self.malformed_frames += 1
            log.debug("%s: ignoring malformed command frame %s: %s", self.name, data.hex(), exc)
            return
        result, value = self._execute(frame.command, frame.argument, frame.value)
        self.transmit(self._response_id, command_wire.encode_response(frame.command, result, frame.argument, value))

    def _execute(self, command: int, argument: int, value: int) -> tuple[FtResult, int]:
        """(result, value to answer) for one command; subclasses implement their command set."""
        return FtResult.UNKNOWN_COMMAND, 0
