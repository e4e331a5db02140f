"""EMCY consumer (CiA 301 7.2.7): decode a node's emergency frames and keep recent history."""

from __future__ import annotations

import collections
import logging
import time
from typing import Callable

from handbus.errors import ProtocolError
from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.emcy import Emcy, EmcyCode, decode_emcy

log = logging.getLogger(__name__)


class EmcyConsumer:
    """Calls ``on_emcy(emcy)`` for each valid EMCY of ``node_id``; keeps the last ``history_len``.

    An EMCY with code 0x0000 is the node's "error reset / no error" notice: it is recorded and
    passed on like the others; ``Emcy.code == EmcyCode.NO_ERROR`` tells it apart.
    """

    def __init__(
        self,
        pump,
        node_id: int,
        *,
        name: str,
        on_emcy: Callable[[Emcy], None] | None = None,
        history_len: int = 32,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.name = name
        self.node_id = node_id
        self.on_emcy = on_emcy
        self._clock = clock
        self._pump = pump
        self._id = cob_id(Function.EMCY, node_id)
        #: (clock time, Emcy), oldest first
        self.history: collections.deque[tuple[float, Emcy]] = collections.deque(maxlen=history_len)
        self.received = 0
        self.malformed = 0
        self._unsubscribe = pump.subscribe(self._id, self._on_frame, node=name)

    @property
    def last(self) -> Emcy | None:
        return self.history[-1][1] if self.history else None

    def close(self) -> None:
        self._unsubscribe()

    def _on_frame(self, msg) -> None:
        try:
            emcy = decode_emcy(bytes(msg.data))
        except ProtocolError as exc:
            self.malformed += 1
            log.debug("%s: ignoring malformed EMCY: %s", self.name, exc)
            return
        self.received += 1
        self.history.append((self._clock(), emcy))
        if emcy.code != EmcyCode.NO_ERROR:
            log.warning("%s: EMCY %s (0x%04X), error register 0x%02X",
                        self.name, emcy.name, emcy.code, emcy.error_register)
        if self.on_emcy is not None:
            try:
                self.on_emcy(emcy)
            except Exception:  # a listener's bug must not take the pump down
                log.exception("%s: EMCY listener failed", self.name)


def describe_emcy(emcy: Emcy) -> str:
    """``EMCY 0x2310 OVERCURRENT, error register 0x03``."""
    known = "" if emcy.name.startswith("0x") else f" {emcy.name}"
    return f"EMCY 0x{emcy.code:04X}{known}, error register 0x{emcy.error_register:02X}"
