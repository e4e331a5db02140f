"""Expedited SDO client (CiA 301 7.2.4.3): read and write one object of one node.

Transfers to one node are serialised (an asyncio.Lock per client): the SDO channel
0x600+id / 0x580+id carries one transfer at a time, and a second request before the first
reply would make both replies ambiguous. The pump gives each identifier one owner, so there
is one SdoClient per node per bus; share it (e.g. ``drive.sdo``) rather than making another.
"""

from __future__ import annotations

import asyncio
import collections
import logging

import can

from handbus.devices.network.errors import (
    DuplicateNodeId,
    SdoAbort,
    SdoProtocolError,
    SdoTimeout,
    SdoValueError,
    object_label,
)
from handbus.errors import ProtocolError
from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.eds import Entry, ObjectDictionary
from handbus.protocol.sdo import (
    AbortCode,
    SdoFrame,
    abort_text,
    decode_response,
    encode_abort,
    encode_read,
    encode_write,
)

log = logging.getLogger(__name__)

#: How many completed transfers a late second answer is recognised by (DuplicateNodeId).
COMPLETED_REMEMBERED = 8

class SdoClient:
    """SDO client of node ``node_id``; ``od`` gives data types, ranges and names of objects.

    ``timeout_s`` bounds each attempt; a timed-out attempt is aborted on the wire (0x05040000)
    so the server drops it, then retried up to ``retries`` times. Aborts from the server are
    never retried: they are answers.
    """

    def __init__(
        self,
        pump,
        node_id: int,
        *,
        od: ObjectDictionary | None = None,
        timeout_s: float = 0.5,
        retries: int = 0,
        name: str | None = None,
    ):
        if not timeout_s > 0:
            raise ValueError(f"SDO timeout must be > 0 s, got {timeout_s}")
        if retries < 0:
            raise ValueError(f"SDO retries must be >= 0, got {retries}")
        self.node_id = node_id
        self.od = od
        self.timeout_s = timeout_s
        self.retries = retries
        self.name = name or f"node {node_id}"
        self._pump = pump
        self._tx_id = cob_id(Function.SDO_REQUEST, node_id)
        self._rx_id = cob_id(Function.SDO_RESPONSE, node_id)
        self._lock = asyncio.Lock()
        self._pending: asyncio.Future | None = None
        self.unexpected_responses = 0   # replies that arrived with no transfer in flight
        # A reply equal to the last one taken, after that transfer completed, is a second
        # node with this id answering too (DuplicateNodeId): counted, and the next transfer refuses.
        self.answered_twice = 0
        self._last_answer: tuple | None = None   # (index, sub, kind) of the last reply taken
        #: (index, sub) of the transfers completed before the one in flight, newest last: a
        #: second node with this id, slower than the first, answers them late (seen up to
        #: two transfers behind on a loaded machine)
        self._completed: collections.deque = collections.deque(maxlen=COMPLETED_REMEMBERED)
        self.timeouts = 0
        self._unsubscribe = pump.subscribe(self._rx_id, self._on_frame, node=self.name)

    @property
    def busy(self) -> bool:
        """A transfer is in flight (its request sent, its answer or timeout not yet in)."""
        return self._lock.locked()

    def close(self) -> None:
        self._unsubscribe()

    # -- public API ------------------------------------------------------------------------
    async def read_raw(self, index: int, sub: int = 0) -> bytes:
        """The 1..4 value bytes the server returns for ``index:sub``."""
        reply = await self._transfer(index, sub, encode_read(index, sub), "read", "read_ok")
        return reply.data

    async def read(self, index: int, sub: int = 0) -> int:
        """Read ``index:sub`` as an integer of the OD entry's data type.

        Without an OD entry the bytes are read as an unsigned little-endian integer; use
        ``read_raw`` when the type matters and the OD does not know it.
        """
        data = await self.read_raw(index, sub)
        entry = self._entry(index, sub)
        if entry is None:
            return int.from_bytes(data, "little", signed=False)
        if len(data) != entry.size:
            raise SdoProtocolError(
                f"{self.name}: SDO read of {self._label(index, sub)} returned {len(data)} bytes, "
                f"the object is {entry.size} bytes ({self._type_name(entry)})",
                node=self.node_id, index=index, subindex=sub,
            )
        return entry.decode(data)

    async def write(self, index: int, sub: int, value: int, *, size: int | None = None) -> None:
        """Write integer ``value`` to ``index:sub``, encoded to the OD entry's data type.

        The value is checked against the entry's range and access before anything is sent
        (SdoValueError). ``size`` (1, 2 or 4 bytes, unsigned) is needed only for objects the
        OD does not describe.
        """
        data = self._encode(index, sub, value, size)
        await self._transfer(index, sub, encode_write(index, sub, data), "write", "write_ok")

    async def write_raw(self, index: int, sub: int, data: bytes) -> None:
        """Write 1..4 bytes as they are (no OD checks)."""
        await self._transfer(index, sub, encode_write(index, sub, bytes(data)), "write", "write_ok")

    # -- encoding --------------------------------------------------------------------------
    def _entry(self, index: int, sub: int) -> Entry | None:
        return None if self.od is None else self.od.get(index, sub)

    def _label(self, index: int, sub: int) -> str:
        entry = self._entry(index, sub)
        return object_label(index, sub, entry.name if entry else None)

    @staticmethod
    def _type_name(entry: Entry) -> str:
        from handbus.protocol.eds import DATA_TYPES

        return DATA_TYPES[entry.data_type][1]

    def _value_error(self, index: int, sub: int, text: str) -> SdoValueError:
        return SdoValueError(f"{self.name}: cannot write {self._label(index, sub)}: {text}",
                             node=self.node_id, index=index, subindex=sub)

    def _encode(self, index: int, sub: int, value: int, size: int | None) -> bytes:
        if isinstance(value, bool) or not isinstance(value, int):
            try:
                as_int = int(value)
            except (TypeError, ValueError, OverflowError):
                as_int = None
            if as_int is None or as_int != value:
                raise self._value_error(index, sub, f"{value!r} is not an integer")
            value = as_int
        entry = self._entry(index, sub)
        if entry is None:
            if size not in (1, 2, 4):
                raise self._value_error(
                    index, sub, "the object dictionary does not describe it; pass size=1, 2 or 4")
            if not 0 <= value < 1 << (8 * size):
                raise self._value_error(index, sub, f"{value} does not fit {size} unsigned bytes")
            return value.to_bytes(size, "little")
        if not entry.writable:
            raise self._value_error(index, sub, f"it is {entry.access} (read-only)")
        lo, hi = entry.limits()
        if not lo <= value <= hi:
            raise self._value_error(
                index, sub, f"{value} is outside its range {lo}..{hi} ({self._type_name(entry)})")
        return entry.encode(value)

    # -- transfer --------------------------------------------------------------------------
    def _send(self, data: bytes) -> None:
        # False from the pump means backlogged (sent later, in order) or failed; a failed
        # request shows up as a timeout, with the abort frame sent like any other.
        self._pump.send(can.Message(arbitration_id=self._tx_id, data=data, is_extended_id=False),
                        node=self.name)

    async def _transfer(self, index: int, sub: int, request: bytes, what: str, ok_kind: str) -> SdoFrame:
        loop = asyncio.get_running_loop()
        async with self._lock:
            self._refuse_if_answered_twice("an SDO request")
            for attempt in range(self.retries + 1):
                fut = loop.create_future()
                self._pending = fut
                try:
                    self._send(request)
                    reply = await asyncio.wait_for(fut, self.timeout_s)
                except asyncio.TimeoutError:
                    self.timeouts += 1
                    # Tell the server to drop the transfer, so a late reply to it is not
                    # taken as the answer to our next request.
                    self._pending = None
                    self._last_answer = None                      # a late reply to this one is no duplicate
                    self._completed.clear()
                    self._send(encode_abort(index, sub, AbortCode.TIMEOUT))
                    if attempt < self.retries:
                        log.info("%s: SDO %s of %s timed out, retrying", self.name, what,
                                 self._label(index, sub))
                        continue
                    tries = f" ({self.retries + 1} attempts)" if self.retries else ""
                    raise SdoTimeout(
                        self.node_id, index, sub,
                        message=(f"{self.name}: no SDO response from node {self.node_id} to the "
                                 f"{what} of {self._label(index, sub)} within {self.timeout_s:g} s"
                                 f"{tries}; is the node powered and on the bus?"),
                    ) from None
                finally:
                    self._pending = None
                checked = self._check_reply(reply, index, sub, what, ok_kind)
                self._completed.append((checked.index, checked.subindex))
                return checked
        raise AssertionError("unreachable")  # pragma: no cover

    def _check_reply(self, reply: SdoFrame | ProtocolError, index: int, sub: int,
                     what: str, ok_kind: str) -> SdoFrame:
        where = f"{self.name}: SDO {what} of {self._label(index, sub)}"
        if isinstance(reply, ProtocolError):
            raise SdoProtocolError(f"{where}: malformed response: {reply}",
                                   node=self.node_id, index=index, subindex=sub)
        if (reply.index, reply.subindex) != (index, sub):
            if (reply.index, reply.subindex) in self._completed:
                # an earlier request's answer, again, while this one is in flight
                self.answered_twice += 1
                self._refuse_if_answered_twice(f"the SDO {what} before this one")
            raise SdoProtocolError(
                f"{where}: the response is for 0x{reply.index:04X}:{reply.subindex:02X} "
                f"({reply.kind}), not the requested object",
                node=self.node_id, index=index, subindex=sub)
        if reply.kind == "abort":
            code = reply.abort_code
            try:
                code = AbortCode(code)
            except ValueError:
                pass
            raise SdoAbort(f"{where} aborted by the node: 0x{int(code):08X} {abort_text(code)}",
                           node=self.node_id, index=index, subindex=sub, code=code)
        if reply.kind != ok_kind:
            raise SdoProtocolError(
                f"{where}: unexpected '{reply.kind}' response (wrong command specifier), "
                f"expected '{ok_kind}'", node=self.node_id, index=index, subindex=sub)
        return reply

    def _on_frame(self, msg) -> None:
        fut = self._pending
        if fut is None or fut.done():
            self.unexpected_responses += 1
            self._note_repeat(msg)
            log.debug("%s: SDO response with no transfer in flight: %s", self.name, bytes(msg.data).hex())
            return
        try:
            reply = decode_response(bytes(msg.data))
            # taken here, not when the transfer resumes: a second answer in the same burst
            # arrives before that
            self._last_answer = (reply.index, reply.subindex, reply.kind)
            fut.set_result(reply)
        except ProtocolError as exc:
            fut.set_result(exc)  # the awaiting transfer turns it into SdoProtocolError

    def _note_repeat(self, msg) -> None:
        try:
            reply = decode_response(bytes(msg.data))
        except ProtocolError:
            return
        if self._last_answer is not None and (reply.index, reply.subindex, reply.kind) == self._last_answer:
            self.answered_twice += 1
            log.warning("%s: node %d answered the SDO %s of 0x%04X:%02X twice: two nodes with this id?",
                        self.name, self.node_id, reply.kind, reply.index, reply.subindex)

    def _refuse_if_answered_twice(self, what: str) -> None:
        if self.answered_twice:
            raise DuplicateNodeId(self.name, self.node_id, what)
