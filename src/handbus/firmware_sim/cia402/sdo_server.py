"""Expedited SDO server (CiA 301 section 7.2.4.3), request on 0x600+id, answer on 0x580+id.

``handle(data)`` turns one request payload into the answer payload, or None when the
request gets no answer. The node decides *whether* SDO is served (not in NMT stopped).

Answers:
- upload (read) -> upload response with the object's size, or an abort;
- expedited download (write) -> download response, or an abort;
- segmented/block transfers, segment requests and unknown command specifiers -> abort
  0x05040001 (this server is expedited only, docs/protocol.md).

No answer (documented, counted):
- a frame whose DLC is not 8 (``malformed_frames``): without the full 8 bytes the index
  it names cannot be trusted, so there is nothing correct to echo in an abort; the client
  sees its own SDO timeout;
- a client abort (command specifier 4): CiA 301 aborts are never confirmed.

An exception other than ``SdoAbort`` (a firmware bug) is answered with 0x08000000 general
error, logged and counted in ``internal_errors`` (the tests require it to stay 0).
"""

from __future__ import annotations

import logging
import struct

from handbus.firmware_sim.cia402.object_dictionary import RuntimeObjectDictionary, SdoAbort
from handbus.protocol.sdo import (
    CCS_DOWNLOAD_INITIATE,
    CCS_UPLOAD_INITIATE,
    CS_ABORT,
    AbortCode,
    encode_abort,
    encode_read_response,
    encode_write_response,
)

_REQUEST = struct.Struct("<BHB4s")
log = logging.getLogger(__name__)


class SdoServer:
    def __init__(self, od: RuntimeObjectDictionary):
        self.od = od
        self.malformed_frames = 0
        self.aborts_sent = 0
        self.client_aborts = 0
        self.internal_errors = 0

    def handle(self, data: bytes) -> bytes | None:
        if len(data) != 8:
            self.malformed_frames += 1
            return None
        cmd, index, sub, payload = _REQUEST.unpack(bytes(data))
        ccs = cmd >> 5
        if ccs == CS_ABORT:
            self.client_aborts += 1
            return None
        try:
            if ccs == CCS_UPLOAD_INITIATE:
                return self._upload(index, sub)
            if ccs == CCS_DOWNLOAD_INITIATE:
                return self._download(cmd, index, sub, payload)
            raise SdoAbort(AbortCode.BAD_COMMAND_SPECIFIER,
                           f"command specifier {ccs} (byte 0x{cmd:02X}); only expedited "
                           "upload (2) and download (1) are served")
        except SdoAbort as exc:
            self.aborts_sent += 1
            return encode_abort(index, sub, exc.code)
        except Exception:  # a firmware bug must not take the node off the bus
            self.internal_errors += 1
            self.aborts_sent += 1
            log.exception("SDO 0x%04X:%d: internal error in the firmware", index, sub)
            return encode_abort(index, sub, AbortCode.GENERAL_ERROR)

    def _upload(self, index: int, sub: int) -> bytes:
        entry = self.od.entry(index, sub)
        value = self.od.read(index, sub)
        return encode_read_response(index, sub, entry.encode(value))

    def _download(self, cmd: int, index: int, sub: int, payload: bytes) -> bytes:
        expedited, size_given = cmd & 0x02, cmd & 0x01
        if not expedited:
            raise SdoAbort(AbortCode.BAD_COMMAND_SPECIFIER,
                           "segmented download not supported (expedited only)")
        entry = self.od.entry(index, sub)
        if not entry.writable:  # access before size: a ro object is refused whatever the size
            raise SdoAbort(AbortCode.READ_ONLY, f"0x{index:04X}:{sub} is {entry.access}")
        if size_given:
            n = 4 - ((cmd >> 2) & 0x03)
            if n > entry.size:
                raise SdoAbort(AbortCode.LENGTH_TOO_HIGH, f"{n} bytes for a {entry.size}-byte object")
            if n < entry.size:
                raise SdoAbort(AbortCode.LENGTH_TOO_LOW, f"{n} bytes for a {entry.size}-byte object")
        # Size not indicated (s=0): CiA 301 lets the server take the object's own size.
        self.od.write(index, sub, entry.decode(payload[:entry.size]))
        return encode_write_response(index, sub)
