"""Request/response over the custom nodes' command and response frames (docs/protocol.md).

The F/T board and the tactile array share this layout: the host sends one 8-byte command
(command, argument, u16 value), the node echoes command and argument with a result and a
u32 value. Only one command is in flight per node (an ``asyncio.Lock``): the echo carries
no transaction id, so a second concurrent command could not be told apart from the first.
A response that does not match the command in flight (a late answer to a command that
already timed out) is counted in ``stray_responses`` and ignored, never taken as the
answer to the next command.
"""

from __future__ import annotations

import asyncio
import logging

import can

from handbus.devices.network.errors import DuplicateNodeId
from handbus.devices.ft_board.errors import CommandNotSent, CommandRejected, CommandTimeout
from handbus.errors import ProtocolError
from handbus.protocol.cob_id import FUNCTION_OF
from handbus.protocol.ft_board import RESULT_TEXT, FtCommand, FtResult, decode_response, encode_command

log = logging.getLogger(__name__)


def command_name(command: int) -> str:
    try:
        return FtCommand(command).name
    except ValueError:
        return f"command 0x{command:02x}"


def result_text(result: int) -> str:
    try:
        return RESULT_TEXT[FtResult(result)]
    except (ValueError, KeyError):
        return f"unknown result code {result}"


def subscribe_command_node(pump, *, node: str, command_id: int, response_id: int, timeout_s: float,
                           streams: dict) -> tuple["CommandChannel", list]:
    """A custom node's subscriptions on the pump (the F/T board's and the tactile array's
    drivers): its CommandChannel and ``streams`` ({arbitration id: callback}). Returns the
    channel and the undo callables (call them last first to close). The pump has one owner per
    id: if one is taken, what was subscribed here is undone before the error goes on."""
    undo: list = []
    try:
        channel = CommandChannel(pump, node=node, command_id=command_id, response_id=response_id,
                                 timeout_s=timeout_s)
        undo.append(channel.close)
        for arbitration_id, callback in streams.items():
            undo.append(pump.subscribe(arbitration_id, callback, node=node))
    except Exception:
        while undo:
            undo.pop()()
        raise
    return channel, undo


class CommandChannel:
    """One node's command/response pair, subscribed on the frame pump."""

    def __init__(self, pump, *, node: str, command_id: int, response_id: int, timeout_s: float):
        if not timeout_s > 0:
            raise ValueError(f"{node}: response timeout must be > 0 s, got {timeout_s!r}")
        self._pump = pump
        self._node = node
        self._command_id = command_id
        self._response_id = response_id
        self.timeout_s = float(timeout_s)
        self._lock = asyncio.Lock()
        # (command, argument, future) of the command in flight, None when idle.
        self._pending: tuple[int, int, asyncio.Future] | None = None
        self.stray_responses = 0
        # The last echo taken, and how often it came again after its command completed: a
        # second node with this id (DuplicateNodeId at the next request).
        self._last_reply = None
        self.answered_twice = 0
        self.malformed_responses = 0
        self._unsubscribe = pump.subscribe(response_id, self._on_response, node=node)

    def close(self) -> None:
        self._unsubscribe()

    async def request(self, command: int, argument: int = 0, value: int = 0) -> int:
        """Send a command, wait for its echo, return the u32 value; raise unless result OK."""
        name = command_name(command)
        async with self._lock:
            if self.answered_twice:
                raise DuplicateNodeId(self._node, FUNCTION_OF.get(self._response_id, (None, "?"))[1], "a command")
            future = asyncio.get_running_loop().create_future()
            self._pending = (command, argument, future)
            try:
                msg = can.Message(arbitration_id=self._command_id, is_extended_id=False,
                                  data=encode_command(command, argument, value))
                try:
                    result, reply_value = await asyncio.wait_for(self._exchange(msg, future, name), self.timeout_s)
                except asyncio.TimeoutError:
                    self._last_reply = None        # a late echo of this one is no duplicate
                    raise CommandTimeout(
                        f"{self._node}: no response to {name} within {self.timeout_s:g} s "
                        f"(response id 0x{self._response_id:03x}): check the node is powered, "
                        "on this bus and configured with this node id",
                        node=self._node, command=name) from None
            finally:
                self._pending = None
        if result != FtResult.OK:
            text = result_text(result)
            raise CommandRejected(f"{self._node}: {name} failed: {text}", node=self._node,
                                  command=name, result=result, result_text=text)
        return reply_value

    async def _exchange(self, msg: can.Message, future: asyncio.Future, name: str) -> tuple[int, int]:
        # send_wait: a frame that waited in the pump's backlog still counts as sent; the
        # response timeout covers that wait too.
        if not await self._pump.send_wait(msg, node=self._node):
            raise CommandNotSent(
                f"{self._node}: {name} could not be sent (the pump dropped it or the bus refused it): "
                "check the bus connection and the pump's tx_errors / tx_dropped counters",
                node=self._node, command=name)
        return await future

    def _on_response(self, msg: can.Message) -> None:
        try:
            reply = decode_response(bytes(msg.data))
        except ProtocolError as exc:
            self.malformed_responses += 1
            log.debug("%s: ignoring malformed response: %s", self._node, exc)
            return
        pending = self._pending
        if pending is None or reply.command != pending[0] or reply.argument != pending[1] or pending[2].done():
            self.stray_responses += 1
            if reply == self._last_reply:
                self.answered_twice += 1
                log.warning("%s: the answer to %s came twice: two nodes with this id?", self._node,
                            command_name(reply.command))
            log.debug("%s: ignoring response %s that matches no command in flight", self._node, reply)
            return
        self._last_reply = reply
        pending[2].set_result((reply.result, reply.value))
