"""Names and decoded values of the hand bus's frames, from the protocol's own definitions.

Which message a frame is comes from the identifier layout (``handbus.protocol.cob_id``);
what it carries comes from the machine-readable definitions shipped with the protocol:
``hand.dbc`` (F/T boards, tactile arrays; read with cantools, its messages are templates at
the base identifier, node n at base + n) and the EDS object dictionaries of the CiA 402
drives (the default PDO mapping's objects, named as the EDS names them). A rig file, when
given, turns node ids into the rig's node names (``FT_SAMPLE_A ft_left``).

    names = BusDictionary(spec)           # spec: RigSpec or None
    names.name(0x103)                     # 'FT_SAMPLE_A ft_left'
    names.template(0x103)                 # ('FT_SAMPLE_A', 3): the message and the node id
    names.decode(msg)                     # {'Gauge0': 2051, ..., 'Sequence': 17, ...}

Decoding runs with cantools on the display path (a monitor redraw, a plot), not per frame
on the bus's hot path.
"""

from __future__ import annotations

import functools

from handbus.protocol import definition_path
from handbus.protocol.cob_id import FUNCTION_OF, Function
from handbus.protocol.emcy import decode_emcy
from handbus.protocol.nmt import NmtState
from handbus.protocol.pdo import MAPPING

__all__ = ["BusDictionary", "nmt_state_name", "DBC_FUNCTIONS"]

#: Functions whose payload hand.dbc describes (message name = function name).
DBC_FUNCTIONS = {Function.FT_SAMPLE_A, Function.FT_SAMPLE_B, Function.TACTILE_SEGMENT,
                 Function.FT_COMMAND, Function.FT_RESPONSE, Function.TACTILE_COMMAND,
                 Function.TACTILE_RESPONSE}
_PDO_FUNCTIONS = {Function.TPDO1: "tpdo1", Function.TPDO2: "tpdo2",
                  Function.RPDO1: "rpdo1", Function.RPDO2: "rpdo2"}
_EDS_OF_KIND = {"servo_amp": "servo_amp.eds", "ball_screw_table": "ball_screw_table.eds"}


def nmt_state_name(state: int | None) -> str:
    """'pre-operational', 'operational', ... ('0x12' for a byte no state has)."""
    if state is None:
        return "-"
    try:
        return NmtState(state).name.lower().replace("_", "-")
    except ValueError:
        return f"0x{state:02x}"


@functools.lru_cache(maxsize=1)
def _dbc():
    import cantools

    return cantools.database.load_file(str(definition_path("hand.dbc")), strict=False)


@functools.lru_cache(maxsize=4)
def _eds(name: str):
    from handbus.protocol.eds import packaged_eds

    return packaged_eds(name)


def _signed(value: int, bits: int) -> int:
    return value - (1 << bits) if value & (1 << (bits - 1)) else value


class BusDictionary:
    def __init__(self, spec=None):
        self.spec = spec
        self._node_names: dict[int, str] = {}
        self._node_kinds: dict[int, str] = {}
        if spec is not None:
            for node in spec.nodes:
                self._node_names[node.node_id] = node.name
                self._node_kinds[node.node_id] = node.kind
        self._names: dict[int, str] = {}

    def node_name(self, node_id: int) -> str:
        return self._node_names.get(node_id, f"node {node_id}")

    def template(self, arbitration_id: int) -> tuple[str, int]:
        """(message name, node id) of an identifier: ('TPDO1', 1), ('SYNC', 0), ('0x7FF', 0)."""
        entry = FUNCTION_OF.get(arbitration_id)
        if entry is None:
            return f"0x{arbitration_id:03X}", 0
        fn, node = entry
        return fn.name, node

    def name(self, arbitration_id: int) -> str:
        """The message's display name: 'FT_SAMPLE_A ft_left', 'TPDO1 gripper', 'SYNC'."""
        cached = self._names.get(arbitration_id)
        if cached is None:
            message, node = self.template(arbitration_id)
            cached = message if node == 0 else f"{message} {self.node_name(node)}"
            self._names[arbitration_id] = cached
        return cached

    def signals(self, message: str) -> list[str]:
        """The field names ``decode`` gives for frames of ``message`` ('FT_SAMPLE_A')."""
        try:
            fn = Function[message]
        except KeyError:
            return []
        if fn in DBC_FUNCTIONS:
            return [s.name for s in _dbc().get_message_by_name(message).signals]
        if fn in _PDO_FUNCTIONS:
            od = _eds("servo_amp.eds")
            return [od.get(index, sub).name for index, sub, _bits in MAPPING[_PDO_FUNCTIONS[fn]]]
        return {Function.HEARTBEAT: ["State"], Function.SYNC: ["Counter"],
                Function.EMCY: ["ErrorCode", "ErrorRegister"]}.get(fn, [])

    def decode(self, msg) -> dict[str, int | float]:
        """The frame's fields by their DBC/EDS names ({} for frames without a definition)."""
        data = bytes(msg.data)
        entry = FUNCTION_OF.get(msg.arbitration_id)
        if entry is None or msg.is_extended_id:
            return {}
        fn, node = entry
        try:
            if fn is Function.SYNC:
                return {"Counter": data[0]} if data else {}
            if fn is Function.NMT:
                return {"Command": data[0], "Node": data[1]} if len(data) == 2 else {}
            if fn in DBC_FUNCTIONS:
                message = _dbc().get_message_by_name(fn.name)
                return dict(message.decode(data, decode_choices=False, scaling=True))
            if fn in _PDO_FUNCTIONS:
                return self._decode_pdo(_PDO_FUNCTIONS[fn], node, data)
            if fn is Function.HEARTBEAT:
                return {"State": data[0]} if data else {}
            if fn is Function.EMCY:
                emcy = decode_emcy(data)
                return {"ErrorCode": emcy.code, "ErrorRegister": emcy.error_register}
        except Exception:  # noqa: BLE001 - a malformed frame decodes to nothing, it is still counted
            return {}
        return {}

    def _decode_pdo(self, pdo: str, node: int, data: bytes) -> dict[str, int]:
        od = _eds(_EDS_OF_KIND.get(self._node_kinds.get(node, ""), "servo_amp.eds"))
        out: dict[str, int] = {}
        bit = 0
        value = int.from_bytes(data, "little")
        for index, sub, bits in MAPPING[pdo]:
            if bit + bits > 8 * len(data):
                break
            raw = (value >> bit) & ((1 << bits) - 1)
            entry = od.get(index, sub)
            signed = entry is not None and entry.codec.format[-1] in "bhiq"
            out[entry.name if entry is not None else f"0x{index:04X}"] = _signed(raw, bits) if signed else raw
            bit += bits
        return out
