"""Drive one emulated node directly, without a bus or a runner: for tests and benchmarks.

Frames go in through ``on_frame`` as python-can messages, the node's transmissions are
captured; simulated time advances by ``step`` (pre_step + the numpy plant), wall time
only when the caller says (``tick``), so watchdog tests never sleep.
"""

from __future__ import annotations

import can

from handbus.protocol import sdo
from handbus.protocol.cob_id import NMT_ID, SYNC_ID, Function, cob_id
from handbus.protocol.nmt import NmtCommand, encode_nmt, encode_sync
from handbus.protocol.pdo import encode_rpdo1, encode_rpdo2

SHUTDOWN, SWITCH_ON, ENABLE_OPERATION, FAULT_RESET = 0x06, 0x07, 0x0F, 0x80


class DriveHarness:
    def __init__(self, node, plant=None, *, boot: bool = True):
        self.node = node
        self.plant = plant
        self.sent: list[tuple[int, bytes]] = []
        self.wall_time = 0.0
        self.sim_time = 0.0
        node.attach(self._capture)
        self.boot_frames = self.tick(0.0) if boot else []

    def _capture(self, arbitration_id: int, data: bytes) -> None:
        self.sent.append((arbitration_id, bytes(data)))

    def take(self) -> list[tuple[int, bytes]]:
        """The frames sent and not yet returned by send/sync/tick, since the last take."""
        frames, self.sent = self.sent, []
        return frames

    def id_of(self, function: Function) -> int:
        return cob_id(function, self.node.node_id)

    # -- input -------------------------------------------------------------------------
    def send(self, arbitration_id: int, data: bytes) -> list[tuple[int, bytes]]:
        """Deliver one frame; returns what the node sent in answer (earlier frames are kept)."""
        before = len(self.sent)
        msg = can.Message(arbitration_id=arbitration_id, data=bytes(data), is_extended_id=False)
        self.node.on_frame(msg, self.wall_time)
        answers, self.sent = self.sent[before:], self.sent[:before]
        return answers

    def nmt(self, command: NmtCommand, node_id: int | None = None) -> list[tuple[int, bytes]]:
        return self.send(NMT_ID, encode_nmt(command, self.node.node_id if node_id is None else node_id))

    def sdo_request(self, payload: bytes) -> list[tuple[int, bytes]]:
        return self.send(self.id_of(Function.SDO_REQUEST), payload)

    def _single_answer(self, answers) -> sdo.SdoFrame:
        """The one SDO response among ``answers``; other frames (EMCY...) stay in ``sent``."""
        response_id = self.id_of(Function.SDO_RESPONSE)
        responses = [data for arbitration_id, data in answers if arbitration_id == response_id]
        self.sent.extend(frame for frame in answers if frame[0] != response_id)
        assert len(responses) == 1, f"expected exactly one SDO answer, got {answers}"
        return sdo.decode_response(responses[0])

    def sdo_read(self, index: int, sub: int = 0) -> sdo.SdoFrame:
        return self._single_answer(self.sdo_request(sdo.encode_read(index, sub)))

    def read_value(self, index: int, sub: int = 0) -> int:
        answer = self.sdo_read(index, sub)
        assert answer.kind == "read_ok", f"read 0x{index:04X}:{sub} aborted 0x{answer.abort_code:08X}"
        return self.node.od.eds[index, sub].decode(answer.data)

    def sdo_write(self, index: int, sub: int, value: int, size: int | None = None) -> sdo.SdoFrame:
        """Write ``value`` encoded as the EDS says (or as ``size`` little-endian bytes)."""
        entry = self.node.od.eds.get(index, sub)
        if size is None and entry is not None:
            raw = entry.encode(value)
        else:
            raw = int(value).to_bytes(size or 4, "little", signed=value < 0)
        return self._single_answer(self.sdo_request(sdo.encode_write(index, sub, raw)))

    def write_ok(self, index: int, sub: int, value: int) -> None:
        answer = self.sdo_write(index, sub, value)
        assert answer.kind == "write_ok", f"write 0x{index:04X}:{sub} = {value} aborted 0x{answer.abort_code:08X}"

    def controlword(self, value: int) -> None:
        self.write_ok(0x6040, 0, value)

    def statusword(self) -> int:
        return self.read_value(0x6041)

    def rpdo1(self, controlword: int, mode: int, target_velocity: int) -> list[tuple[int, bytes]]:
        return self.send(self.id_of(Function.RPDO1), encode_rpdo1(controlword, mode, target_velocity))

    def rpdo2(self, target_position: int, target_torque: int) -> list[tuple[int, bytes]]:
        return self.send(self.id_of(Function.RPDO2), encode_rpdo2(target_position, target_torque))

    def sync(self, counter: int | None = None) -> list[tuple[int, bytes]]:
        """A SYNC frame as the runner delivers it: on_frame, then on_sync; returns the answers."""
        answers = self.send(SYNC_ID, encode_sync(counter))
        before = len(self.sent)
        self.node.on_sync(counter, self.sim_time)
        answers += self.sent[before:]
        del self.sent[before:]
        return answers

    def tick(self, wall_time: float) -> list[tuple[int, bytes]]:
        """One wall-clock tick at ``wall_time`` (s); returns what the node sent."""
        before = len(self.sent)
        self.wall_time = wall_time
        self.node.on_wall_tick(wall_time)
        answers, self.sent = self.sent[before:], self.sent[:before]
        return answers

    def enable(self, mode: int | None = None) -> None:
        """Select ``mode`` and walk the power state machine to operation enabled over SDO."""
        if mode is not None:
            self.write_ok(0x6060, 0, mode)
        for word in (SHUTDOWN, SWITCH_ON, ENABLE_OPERATION):
            self.controlword(word)

    # -- physics -----------------------------------------------------------------------
    def step(self, dt: float, n: int = 1) -> None:
        for _ in range(n):
            self.node.pre_step(None, dt)
            if self.plant is not None and hasattr(self.plant, "step"):
                self.plant.step(dt)
            self.sim_time += dt
            self.node.on_sim_step(self.sim_time)
