"""Decode SocketCAN error frames into typed values.

SocketCAN reports controller and bus trouble as pseudo frames: python-can hands them over
as ``Message(is_error_frame=True)`` with the error class bits in ``arbitration_id`` and
details in the 8 data bytes, laid out as in ``linux/can/error.h``. Drivers and tools want
"the bus went off" or "node 3 stops ACKing", not bit masks, so this module turns one error
frame into a :class:`BusError` carrying a set of :class:`BusErrorKind` plus the details.

A ``BusError`` is a value describing what the controller saw; it is not an exception
(handbus exceptions live in :mod:`handbus.errors`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import can

__all__ = [
    "BusError",
    "BusErrorKind",
    "ControllerStatus",
    "ProtocolViolation",
    "ProtocolLocation",
    "TransceiverStatus",
    "decode_error_frame",
]

# error class (mask) in can_id, linux/can/error.h
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CNT = 0x200  # data[6], data[7] hold the TX / RX error counters
_KNOWN_CLASSES = 0x3FF


class BusErrorKind(enum.Enum):
    """What happened, one name per thing a driver or an operator acts on."""

    TX_TIMEOUT = "tx_timeout"  # the netdevice driver timed out a transmission
    LOST_ARBITRATION = "lost_arbitration"
    ERROR_WARNING = "error_warning"  # an error counter reached 96
    ERROR_PASSIVE = "error_passive"  # an error counter exceeded 127
    ERROR_ACTIVE = "error_active"  # recovered to error active
    CONTROLLER_OVERFLOW = "controller_overflow"  # RX or TX buffer overflow in the controller
    CONTROLLER = "controller"  # controller problem, unspecified
    PROTOCOL_VIOLATION = "protocol_violation"  # bit, form, stuff... error; see details
    TRANSCEIVER = "transceiver"  # wiring: CANH/CANL open or shorted
    NO_ACK = "no_ack"  # nobody acknowledged our frame (no other node, or unpowered bus)
    BUS_OFF = "bus_off"  # TX error counter reached 256: the controller left the bus
    BUS_ERROR = "bus_error"  # generic bus error (may flood)
    RESTARTED = "restarted"  # the controller was restarted after bus off
    UNKNOWN = "unknown"  # class bits this decoder does not know


class ControllerStatus(enum.IntFlag):
    """data[1] of a CAN_ERR_CRTL frame."""

    UNSPECIFIED = 0x00
    RX_OVERFLOW = 0x01
    TX_OVERFLOW = 0x02
    RX_WARNING = 0x04
    TX_WARNING = 0x08
    RX_PASSIVE = 0x10
    TX_PASSIVE = 0x20
    ACTIVE = 0x40


class ProtocolViolation(enum.IntFlag):
    """data[2] of a CAN_ERR_PROT frame: the type of violation."""

    UNSPECIFIED = 0x00
    BIT = 0x01  # single bit error
    FORM = 0x02  # frame format error
    STUFF = 0x04  # bit stuffing error
    BIT0 = 0x08  # unable to send dominant bit
    BIT1 = 0x10  # unable to send recessive bit
    OVERLOAD = 0x20  # bus overload
    ACTIVE = 0x40  # active error announcement
    TX = 0x80  # error occurred on transmission


class ProtocolLocation(enum.IntEnum):
    """data[3] of a CAN_ERR_PROT frame: where in the frame the violation was seen."""

    UNSPECIFIED = 0x00
    SOF = 0x03
    ID28_21 = 0x02
    ID20_18 = 0x06
    SRTR = 0x04
    IDE = 0x05
    ID17_13 = 0x07
    ID12_05 = 0x0F
    ID04_00 = 0x0E
    RTR = 0x0C
    RES1 = 0x0D
    RES0 = 0x09
    DLC = 0x0B
    DATA = 0x0A
    CRC_SEQ = 0x08
    CRC_DEL = 0x18
    ACK = 0x19
    ACK_DEL = 0x1B
    EOF = 0x1A
    INTERM = 0x12


class TransceiverStatus(enum.IntEnum):
    """data[4] of a CAN_ERR_TRX frame."""

    UNSPECIFIED = 0x00
    CANH_NO_WIRE = 0x04
    CANH_SHORT_TO_BAT = 0x05
    CANH_SHORT_TO_VCC = 0x06
    CANH_SHORT_TO_GND = 0x07
    CANL_NO_WIRE = 0x40
    CANL_SHORT_TO_BAT = 0x50
    CANL_SHORT_TO_VCC = 0x60
    CANL_SHORT_TO_GND = 0x70
    CANL_SHORT_TO_CANH = 0x80


@dataclass(frozen=True, slots=True)
class BusError:
    """One decoded error frame.

    Detail fields are ``None`` unless the matching class bit was set. Values that
    ``error.h`` does not define are kept as plain ints, never dropped.
    """

    kinds: frozenset[BusErrorKind]
    timestamp: float
    raw: can.Message
    controller: ControllerStatus | None = None
    protocol: ProtocolViolation | None = None
    location: ProtocolLocation | int | None = None
    transceiver: TransceiverStatus | int | None = None
    lost_arbitration_bit: int | None = None  # bit number in the bitstream, None if unknown
    tx_error_count: int | None = None
    rx_error_count: int | None = None

    def __str__(self) -> str:
        parts = ", ".join(sorted(k.value for k in self.kinds))
        extra = []
        if self.controller is not None:
            extra.append(f"controller={self.controller!r}")
        if self.protocol is not None:
            extra.append(f"protocol={self.protocol!r} at {self.location!r}")
        if self.transceiver is not None:
            extra.append(f"transceiver={self.transceiver!r}")
        if self.tx_error_count is not None:
            extra.append(f"tec={self.tx_error_count} rec={self.rx_error_count}")
        return f"bus error [{parts}]" + (f" ({'; '.join(extra)})" if extra else "")


def _as_enum(enum_cls, value: int):
    try:
        return enum_cls(value)
    except ValueError:
        return value


def decode_error_frame(msg: can.Message) -> BusError:
    """Decode one SocketCAN error frame. Never raises: short frames decode what they have."""
    cls = msg.arbitration_id
    data = bytes(msg.data) + bytes(8 - min(len(msg.data), 8))  # pad short frames with 0
    kinds: set[BusErrorKind] = set()
    controller = protocol = location = transceiver = lost_bit = None
    tec = rec = None

    if cls & CAN_ERR_TX_TIMEOUT:
        kinds.add(BusErrorKind.TX_TIMEOUT)
    if cls & CAN_ERR_LOSTARB:
        kinds.add(BusErrorKind.LOST_ARBITRATION)
        lost_bit = data[0] or None  # 0 = unspecified
    if cls & CAN_ERR_CRTL:
        controller = ControllerStatus(data[1])  # IntFlag keeps unknown bits
        if controller & (ControllerStatus.RX_WARNING | ControllerStatus.TX_WARNING):
            kinds.add(BusErrorKind.ERROR_WARNING)
        if controller & (ControllerStatus.RX_PASSIVE | ControllerStatus.TX_PASSIVE):
            kinds.add(BusErrorKind.ERROR_PASSIVE)
        if controller & (ControllerStatus.RX_OVERFLOW | ControllerStatus.TX_OVERFLOW):
            kinds.add(BusErrorKind.CONTROLLER_OVERFLOW)
        if controller & ControllerStatus.ACTIVE:
            kinds.add(BusErrorKind.ERROR_ACTIVE)
        if not controller:
            kinds.add(BusErrorKind.CONTROLLER)
    if cls & CAN_ERR_PROT:
        kinds.add(BusErrorKind.PROTOCOL_VIOLATION)
        protocol = ProtocolViolation(data[2])
        location = _as_enum(ProtocolLocation, data[3])
    if cls & CAN_ERR_TRX:
        kinds.add(BusErrorKind.TRANSCEIVER)
        transceiver = _as_enum(TransceiverStatus, data[4])
    if cls & CAN_ERR_ACK:
        kinds.add(BusErrorKind.NO_ACK)
    if cls & CAN_ERR_BUSOFF:
        kinds.add(BusErrorKind.BUS_OFF)
    if cls & CAN_ERR_BUSERROR:
        kinds.add(BusErrorKind.BUS_ERROR)
    if cls & CAN_ERR_RESTARTED:
        kinds.add(BusErrorKind.RESTARTED)
    if cls & ~_KNOWN_CLASSES or (not kinds and not cls & CAN_ERR_CNT):
        kinds.add(BusErrorKind.UNKNOWN)
    # Counters: valid when CAN_ERR_CNT is set (Linux >= 6.x); older kernels and several
    # drivers fill data[6..7] of controller frames without the flag, so take them when
    # the frame is full length and they are nonzero.
    if cls & CAN_ERR_CNT or (len(msg.data) >= 8 and (data[6] or data[7])):
        tec, rec = data[6], data[7]

    return BusError(
        kinds=frozenset(kinds),
        timestamp=msg.timestamp,
        raw=msg,
        controller=controller,
        protocol=protocol,
        location=location,
        transceiver=transceiver,
        lost_arbitration_bit=lost_bit,
        tx_error_count=tec,
        rx_error_count=rec,
    )
