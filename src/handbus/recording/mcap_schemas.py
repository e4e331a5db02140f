"""The channels of an MCAP recording (and of the live view): topics, JSON Schemas, messages.

Every message is JSON (``message_encoding = "json"``) with a JSON Schema (``jsonschema``
encoding), so Foxglove, PlotJuggler and ``mcap cat --json`` read them without generated code.
Where one of Foxglove's well-known schemas fits, the schema carries its name and its field
layout, so Foxglove's panels recognise it:

    topic                      schema                 from
    /can/frames                handbus.CanFrame       every frame, received or sent
    /<device>/wrench           handbus.Wrench         an F/T board (daemon: N, N m)
    /<device>/joint_states     foxglove.JointStates   a drive: position, velocity, effort (torque)
    /<device>/motor            handbus.MotorState     a drive: position, velocity, current, CiA 402 state
    /<device>/tactile          handbus.TactileContact a tactile array: total force, centre of pressure
    /<device>/image            foxglove.RawImage      a tactile array's image, mono8 (see below)
    /grasp                     handbus.GraspForce     the grasp controller: force vs its reference
    /<device>/telemetry        handbus.Telemetry      anything else (bus, loop, wire-unit rows)

Foxglove has no wrench schema; handbus.Wrench is laid out as ROS's geometry_msgs/Wrench
(``force.{x,y,z}``, ``torque.{x,y,z}``) so plot paths read the same in both worlds.

Tactile image: the 86 taxels placed in their 10 x 9 grid (protocol.tactile_layout; the four
corners are 0), one byte per taxel, the pressure in codes of the array's pressure LSB (the
``pressure_lsb_pa`` of the /<device>/tactile rows: Pa per code). A recording's images are
the wire's codes; the live view's are the driver's baseline-subtracted pressure / LSB.

Every message has ``timestamp`` (wall clock, ``{sec, nsec}``: the MCAP log time); the
telemetry ones also ``t`` (the rig's clock, s) and ``seq`` (per device, as over MQTT).
"""

from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass

import numpy as np

from handbus.protocol.tactile_layout import COLUMNS, ROWS, TAXEL_COUNT, TAXEL_ROW_COL

CAN_TOPIC = "/can/frames"
GRASP_TOPIC = "/grasp"
WRENCH_FIELDS = ("fx", "fy", "fz", "mx", "my", "mz")
_DRIVE_FIELDS = ("position", "velocity", "current")
_TACTILE_FIELDS = ("total_force", "cop_x", "cop_y")

_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
         "required": ["sec", "nsec"]}
_NUM = {"type": ["number", "null"]}            # null: no reading (JSON has no NaN)
_VEC3 = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}, "required": ["x", "y", "z"]}
_SAMPLE = {"timestamp": _TIME, "seq": {"type": "integer", "minimum": 0}, "t": {"type": "number"}}


def _object(title: str, description: str, properties: dict, required: list[str], *, extra: bool = False) -> dict:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "description": description,
            "type": "object", "properties": properties, "required": required, "additionalProperties": extra}


SCHEMAS: dict[str, dict] = {
    "handbus.CanFrame": _object(
        "handbus.CanFrame", "One CAN frame as on the wire (data as hex); rx false: sent by the recording host.",
        {"timestamp": _TIME, "id": {"type": "integer", "minimum": 0, "maximum": 0x1FFFFFFF},
         "extended": {"type": "boolean"}, "remote": {"type": "boolean"}, "error": {"type": "boolean"},
         "fd": {"type": "boolean"}, "brs": {"type": "boolean"}, "esi": {"type": "boolean"},
         "dlc": {"type": "integer", "minimum": 0, "maximum": 64},
         "data": {"type": "string", "pattern": "^([0-9a-f]{2})*$"}, "rx": {"type": "boolean"}},
        ["timestamp", "id", "extended", "remote", "error", "dlc", "data", "rx"]),
    "handbus.Wrench": _object(
        "handbus.Wrench", "An F/T board's wrench (N, N m, sensor frame), laid out as geometry_msgs/Wrench.",
        {**_SAMPLE, "force": _VEC3, "torque": _VEC3, "saturated": {"type": "boolean"}, "valid": {"type": "boolean"}},
        ["timestamp", "seq", "t", "force", "torque"]),
    "foxglove.JointStates": _object(
        "foxglove.JointStates", "Foxglove's JointStates: one joint per drive (m or rad, m/s or rad/s, N or N m).",
        {"timestamp": _TIME, "joints": {"type": "array", "items": {
            "type": "object", "required": ["name"],
            "properties": {"name": {"type": "string"}, "position": {"type": "number"}, "velocity": {"type": "number"},
                           "acceleration": {"type": "number"}, "effort": {"type": "number"}}}}},
        ["timestamp", "joints"], extra=True),
    "handbus.MotorState": _object(
        "handbus.MotorState", "A drive's state as the daemon reports it (docs/mqtt_api.md, servo_amp).",
        {**_SAMPLE, "position": _NUM, "velocity": _NUM, "current": _NUM, "torque": _NUM,
         "statusword": {"type": ["integer", "null"]}, "state": {"type": ["string", "null"]},
         "fault": {"type": ["string", "boolean", "null"]}},
        ["timestamp", "seq", "t", "position", "velocity", "current"], extra=True),
    "handbus.TactileContact": _object(
        "handbus.TactileContact", "A tactile array's contact: total normal force (N), centre of pressure (m, pad frame).",
        {**_SAMPLE, "total_force": _NUM, "cop_x": _NUM, "cop_y": _NUM}, ["timestamp", "seq", "t", "total_force"],
        extra=True),
    "foxglove.RawImage": _object(
        "foxglove.RawImage", "Foxglove's RawImage: a tactile image, one mono8 pixel per taxel (pressure codes).",
        {"timestamp": _TIME, "frame_id": {"type": "string"}, "width": {"type": "integer", "minimum": 0},
         "height": {"type": "integer", "minimum": 0}, "encoding": {"type": "string"},
         "step": {"type": "integer", "minimum": 0}, "data": {"type": "string", "contentEncoding": "base64"}},
        ["timestamp", "frame_id", "width", "height", "encoding", "step", "data"]),
    "handbus.GraspForce": _object(
        "handbus.GraspForce", "The grasp controller's measured grasp force per finger against its reference (N).",
        {"timestamp": _TIME, "t": {"type": "number"}, "force": _NUM, "reference": _NUM,
         "controller": {"type": "string"}},
        ["timestamp", "t", "force", "reference", "controller"]),
    "handbus.Telemetry": _object(
        "handbus.Telemetry", "A telemetry row with no more specific schema: seq, t and the device's fields.",
        dict(_SAMPLE), ["timestamp", "seq", "t"], extra=True),
}


def schema_bytes(name: str) -> bytes:
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()


@dataclass(frozen=True)
class Message:
    topic: str
    schema: str
    body: dict


def stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _num(v):
    """A JSON number or null (NaN and missing readings are null)."""
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _jsonable(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, np.generic):
        return _jsonable(v.item())
    return v


def can_frame(msg, log_ns: int) -> Message:
    data = bytes(msg.data or b"")
    return Message(CAN_TOPIC, "handbus.CanFrame", {
        "timestamp": stamp(log_ns), "id": int(msg.arbitration_id), "extended": bool(msg.is_extended_id),
        "remote": bool(msg.is_remote_frame), "error": bool(msg.is_error_frame), "fd": bool(msg.is_fd),
        "brs": bool(msg.bitrate_switch), "esi": bool(msg.error_state_indicator), "dlc": int(msg.dlc),
        "data": data.hex(), "rx": bool(msg.is_rx)})


def telemetry_messages(device: str, seq: int, t: float, values: dict, log_ns: int) -> list[Message]:
    """The messages of one telemetry row, by the fields it has (the daemon's units, or the
    wire units of a --direct recording, which fall to handbus.Telemetry except tactile)."""
    head = {"timestamp": stamp(log_ns), "seq": int(seq), "t": float(t)}
    base = f"/{device}"
    if all(k in values for k in WRENCH_FIELDS):
        w = [_num(values[k]) for k in WRENCH_FIELDS]
        body = {**head, "force": {"x": w[0], "y": w[1], "z": w[2]}, "torque": {"x": w[3], "y": w[4], "z": w[5]}}
        for flag in ("saturated", "valid"):
            if flag in values and values[flag] is not None:
                body[flag] = bool(values[flag])
        return [Message(f"{base}/wrench", "handbus.Wrench", body)]
    if all(k in values for k in _DRIVE_FIELDS):
        motor = {**head, **{k: _jsonable(v) for k, v in values.items()}}
        for k in (*_DRIVE_FIELDS, "torque"):
            if k in motor:
                motor[k] = _num(motor[k])
        joint = {"name": device}
        for key, field in (("position", "position"), ("velocity", "velocity"), ("torque", "effort")):
            v = _num(values.get(key))
            if v is not None:
                joint[field] = v        # JointStates has no null: a missing reading is left out
        return [Message(f"{base}/motor", "handbus.MotorState", motor),
                Message(f"{base}/joint_states", "foxglove.JointStates", {"timestamp": head["timestamp"],
                                                                          "joints": [joint]})]
    body = {**head, **{k: _jsonable(v) for k, v in values.items() if k not in head}}
    if all(k in values for k in _TACTILE_FIELDS):
        for k in _TACTILE_FIELDS:
            body[k] = _num(values[k])
        return [Message(f"{base}/tactile", "handbus.TactileContact", body)]
    return [Message(f"{base}/telemetry", "handbus.Telemetry", body)]


def tactile_image(device: str, codes, log_ns: int) -> Message:
    """The 86 pressure codes of one image as a 10 x 9 mono8 foxglove.RawImage."""
    codes = (np.frombuffer(bytes(codes), dtype=np.uint8) if isinstance(codes, (bytes, bytearray, memoryview))
             else np.asarray(codes, dtype=np.uint8))
    if codes.shape != (TAXEL_COUNT,):
        raise ValueError(f"a tactile image has {TAXEL_COUNT} taxels, got shape {codes.shape}")
    grid = np.zeros((ROWS, COLUMNS), dtype=np.uint8)
    grid[TAXEL_ROW_COL[:, 0], TAXEL_ROW_COL[:, 1]] = codes
    return Message(f"/{device}/image", "foxglove.RawImage", {
        "timestamp": stamp(log_ns), "frame_id": device, "width": COLUMNS, "height": ROWS, "encoding": "mono8",
        "step": COLUMNS, "data": base64.b64encode(grid.tobytes()).decode()})


def grasp_force(t: float, force, reference, controller: str, log_ns: int) -> Message:
    return Message(GRASP_TOPIC, "handbus.GraspForce", {"timestamp": stamp(log_ns), "t": float(t),
                                                       "force": _num(force), "reference": _num(reference),
                                                       "controller": controller})


def encode(message: Message) -> bytes:
    return json.dumps(message.body, separators=(",", ":"), allow_nan=False).encode()


MCAP_MAGIC = b"\x89MCAP0\r\n"


def is_mcap(path) -> bool:
    """An MCAP file by its magic bytes (not by its name); needs no mcap package."""
    try:
        with open(path, "rb") as f:
            return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False
