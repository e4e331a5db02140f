"""Errors the device drivers raise. All derive from handbus.errors.HandbusError.

Every message names the node and, where there is one, the object at fault, and says what to
do about it: these reach the operator through handctl and the daemon's MQTT replies.
"""

from __future__ import annotations

from handbus.errors import HandbusError


def object_label(index: int, subindex: int, name: str | None = None) -> str:
    """``0x6073:00 'Max current'``: how an object is named in every SDO error."""
    label = f"0x{index:04X}:{subindex:02X}"
    return f"{label} '{name}'" if name else label


class SdoError(HandbusError):
    """An SDO transfer failed. ``node``, ``index``, ``subindex`` say which one."""

    def __init__(self, message: str, *, node: int, index: int, subindex: int):
        super().__init__(message)
        self.node = node
        self.index = index
        self.subindex = subindex


class SdoTimeout(SdoError):
    """The server did not answer in time (the client has sent it an abort 0x05040000)."""

    def __init__(self, node: int, index: int, sub: int, *, message: str | None = None):
        super().__init__(
            message or f"node {node}: no SDO response for {object_label(index, sub)}",
            node=node, index=index, subindex=sub,
        )


class SdoAbort(SdoError):
    """The server aborted the transfer; ``code`` is the CiA 301 abort code."""

    def __init__(self, message: str, *, node: int, index: int, subindex: int, code: int):
        super().__init__(message, node=node, index=index, subindex=subindex)
        self.code = code


class SdoProtocolError(SdoError):
    """The server answered something that is not a valid reply to the request."""


class SdoValueError(SdoError, ValueError):
    """A value cannot be written: outside the object's range, or the object is read-only.

    Raised before anything is sent.
    """


class DeviceFault(HandbusError):
    """A device reported a fault (FAULT statusword, EMCY, homing error) or disappeared."""


class DeviceTimeout(HandbusError):
    """A device did not reach an expected state in time; the message names where it stuck."""


class LimitError(HandbusError, ValueError):
    """A command lies outside a configured limit; nothing was sent."""


class NotReady(HandbusError):
    """A command was given to a drive that is not in OPERATION_ENABLED (or is faulted)."""


class PdoMappingError(HandbusError):
    """A drive's PDO mapping differs from the handbus default mapping the codecs assume."""


class DuplicateNodeId(HandbusError):
    """One request, two answers: two nodes with one node id on this bus (a second hand-sim on
    the same udp_multicast port, or two devices set to the same id). Every answer after the
    first is then ambiguous (a second answer lands on the next request), so the transfer
    stops here with what to do instead of a garbled identity."""

    def __init__(self, name: str, node_id: int, what: str):
        super().__init__(
            f"{name}: node {node_id} answered {what} twice: two nodes with id {node_id} are on this bus "
            f"(a second hand-sim on the same bus, or two devices set to one id); stop one of them, or "
            f"put the emulator on its own bus (hand-sim --port N)")
        self.node_id = node_id
