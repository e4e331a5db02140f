"""The versioned message schemas of hand-daemon's MQTT API (version ``API_VERSION``), as
JSON Schema (draft 2020-12) dicts, and a validator for the subset they use.

docs/mqtt_api.md is the prose of the same thing. The daemon checks every request's
parameters against ``COMMAND_PARAMS[name]`` before its handler runs, so a bad request is
answered with ``bad_params`` naming the field, the value and the allowed range, and
nothing moves. Ranges that depend on the rig (a servo's max velocity, the table's travel)
are checked by the handlers against the rig file.

The validator is written here (a few dozen lines) rather than taken from the jsonschema
package, which handbus does not depend on; tests/daemon check that both agree.
"""

from __future__ import annotations

import math
from typing import Any

from handbus.daemon.api.topics import API_VERSION, COMMANDS

_NUMBER = {"type": "number"}
_NAME = {"type": "string", "minLength": 1, "maxLength": 64}
#: A test load's component (N or N m): far beyond any sensor's range, short of overflowing the emulator.
_LOAD = {"type": "number", "minimum": -1e4, "maximum": 1e4}


def _object(properties: dict | None = None, required: tuple[str, ...] = (), *, extra: bool | dict = False) -> dict:
    schema: dict[str, Any] = {"type": "object", "properties": properties or {}, "additionalProperties": extra}
    if required:
        schema["required"] = list(required)
    return schema


def _six(item: dict) -> dict:
    """An array of exactly six ``item``s (a wrench Fx..Mz, the six gain registers)."""
    return {"type": "array", "items": item, "minItems": 6, "maxItems": 6}


#: Parameters of each command (the JSON payload of cmd/<name>; empty payload = {}).
COMMAND_PARAMS: dict[str, dict] = {
    "info": _object(),
    "arm": _object(),
    "disarm": _object(),
    "enable": _object({"device": _NAME}),
    "disable": _object({"device": _NAME}),
    "select_controller": _object({"name": _NAME}, ("name",)),
    # controller: a catalog grasp controller (default: the selected one); any other parameter
    # is a number checked against that controller's spec (handbus.controllers.catalog).
    "grasp": _object({"force": {"type": "number", "exclusiveMinimum": 0, "maximum": 10.0}, "controller": _NAME},
                     extra=_NUMBER),
    "release": _object(),
    # Names and ranges of the settable parameters are in handbus.daemon.controllers.PARAMS;
    # the schema only says "numbers by name".
    "set_params": {"type": "object", "minProperties": 1,
                   "additionalProperties": {"type": ["number", "null"]}},
    "tare": _object({"device": _NAME, "samples": {"type": "integer", "minimum": 1, "maximum": 5000}}, ("device",)),
    "jog": _object({"axis": _NAME,
                    "velocity": _NUMBER,
                    "hold_s": {"type": "number", "minimum": 0.05, "maximum": 2.0},
                    "to": _NUMBER, "by": _NUMBER,
                    "speed": {"type": "number", "exclusiveMinimum": 0}}, ("axis",)),
    "record_start": _object({"dir": {"type": "string", "minLength": 1, "maxLength": 4096},
                             "format": {"enum": ["blf", "mcap"]}}),
    "record_stop": _object(),
    "estop": _object({"reason": {"type": "string", "maxLength": 200}}),
    "reset": _object(),
    # Averages raw tactile images for calibration (handctl calibrate tactile); moves nothing.
    "tactile_capture": _object({"device": _NAME, "images": {"type": "integer", "minimum": 1, "maximum": 200}},
                               ("device",)),
    # The F/T calibration through the daemon (handctl calibrate ft): the board's calibration
    # and gains, raw samples, new gain registers, a new calibration, and (--sim only) a known
    # test load on the emulated sensor (null takes it off).
    "ft_info": _object({"device": _NAME}, ("device",)),
    "ft_capture": _object({"device": _NAME, "samples": {"type": "integer", "minimum": 1, "maximum": 500},
                           "discard": {"type": "integer", "minimum": 0, "maximum": 500}}, ("device",)),
    "ft_gains": _object({"device": _NAME, "registers": _six({"type": "integer", "minimum": 1, "maximum": 65535})},
                        ("device", "registers")),
    "ft_calibration": _object({"device": _NAME, "calibration": {"type": "string", "minLength": 1, "maxLength": 20000}},
                              ("device", "calibration")),
    # The controller catalog and what this rig serves of it; moves nothing.
    "controllers": _object(),
    "sim_load": _object({"device": _NAME, "wrench": {**_six(_LOAD), "type": ["array", "null"]}},
                        ("device", "wrench")),
    # --sim only: the emulated arm the hand hangs on (not on the hand's bus), m above home.
    "sim_arm": _object({"height": {"type": "number", "minimum": -0.05, "maximum": 0.1},
                        "time_s": {"type": "number", "exclusiveMinimum": 0, "maximum": 20}}, ("height",)),
    # One finger of a hand pressing in the force-constrained position mode (catalog finger_press);
    # the other parameters are the entry's own, checked against its specs.
    "press": _object({"finger": {"enum": ["thumb", "index", "middle"]}, "f_max": _NUMBER, "travel": _NUMBER,
                      "press_s": _NUMBER, "g_dis": _NUMBER, "k_pp": _NUMBER, "k_vp": _NUMBER, "k_pf": _NUMBER,
                      "crossfade_s": _NUMBER}),
    # --sim only: the emulated wall plate gap m ahead of a finger's pad at its start posture.
    "sim_wall": _object({"finger": {"enum": ["thumb", "index", "middle"]},
                         "gap": {"type": "number", "minimum": 0.0, "maximum": 0.05}}),
}
assert set(COMMAND_PARAMS) == set(COMMANDS), "every command of api/topics.py needs a schema"

ERROR_CODES = ("bad_json", "unknown_command", "bad_params", "not_armed", "wrong_state", "device_fault",
               "unknown_device", "busy", "timeout", "not_sim", "forbidden_path", "retained", "internal")
STATES = ("offline", "ready", "armed", "running", "fault", "estop")

REPLY = {
    "oneOf": [
        _object({"ok": {"const": True}, "result": {"type": "object"}}, ("ok", "result")),
        _object({"ok": {"const": False},
                 "error": _object({"code": {"enum": list(ERROR_CODES)}, "message": {"type": "string", "minLength": 1}},
                                  ("code", "message"))}, ("ok", "error")),
    ]
}

STATUS = _object({
    "api": {"const": API_VERSION}, "rig": _NAME, "state": {"enum": list(STATES)},
    "pid": {"type": "integer"}, "time": _NUMBER, "controller": {"type": ["string", "null"]},
    "recording": {"type": "boolean"}, "reason": {"type": "string"}, "active": {"type": "array"},
}, ("api", "rig", "state"), extra=True)

TELEMETRY = _object({"seq": {"type": "integer", "minimum": 0}, "t": _NUMBER}, ("seq", "t"), extra=True)

EVENT = _object({"kind": {"type": "string"}, "time": _NUMBER, "t": _NUMBER}, ("kind", "time", "t"), extra=True)


class SchemaError(ValueError):
    """``path`` is where in the message (e.g. "hold_s"); the message says what is wrong."""


_TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
}


def _where(path: str) -> str:
    return f"'{_cut(path, 80)}'" if path else "the message"


def _cut(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[:limit] + "..."


def _show(value: Any) -> str:
    """``repr(value)`` cut short: an error message quotes a value, never a whole payload."""
    return _cut(repr(value), 80)


def validate(value: Any, schema: dict, path: str = "") -> None:
    """Raise SchemaError for the first thing in ``value`` that ``schema`` does not allow."""
    if "oneOf" in schema:
        errors = []
        for option in schema["oneOf"]:
            try:
                validate(value, option, path)
                return
            except SchemaError as exc:
                errors.append(str(exc))
        raise SchemaError(f"{_where(path)} matches none of the allowed forms: " + " / ".join(errors))
    kinds = schema.get("type")
    if kinds is not None:
        kinds = [kinds] if isinstance(kinds, str) else kinds
        if not any(_TYPES[k](value) for k in kinds):
            raise SchemaError(f"{_where(path)} must be {' or '.join(kinds)}, got {json_type(value)} {_show(value)}")
    if "const" in schema and value != schema["const"]:
        raise SchemaError(f"{_where(path)} must be {schema['const']!r}, got {_show(value)}")
    if "enum" in schema and value not in schema["enum"]:
        raise SchemaError(f"{_where(path)} must be one of {', '.join(map(str, schema['enum']))}; got {_show(value)}")
    if _TYPES["number"](value):
        if isinstance(value, float) and not math.isfinite(value):
            raise SchemaError(f"{_where(path)} must be a finite number, got {_show(value)}")
        if "minimum" in schema and value < schema["minimum"]:
            raise SchemaError(f"{_where(path)} = {_show(value)} is below the minimum {schema['minimum']!r}")
        if "maximum" in schema and value > schema["maximum"]:
            raise SchemaError(f"{_where(path)} = {_show(value)} is above the maximum {schema['maximum']!r}")
        if "exclusiveMinimum" in schema and value <= schema["exclusiveMinimum"]:
            raise SchemaError(f"{_where(path)} = {_show(value)} must be greater than {schema['exclusiveMinimum']!r}")
    if isinstance(value, str):
        if len(value) < schema.get("minLength", 0):
            raise SchemaError(f"{_where(path)} must not be empty")
        if "maxLength" in schema and len(value) > schema["maxLength"]:
            raise SchemaError(f"{_where(path)} is longer than {schema['maxLength']} characters")
    if isinstance(value, list):
        if len(value) < schema.get("minItems", 0):
            raise SchemaError(f"{_where(path)} needs at least {schema['minItems']} item(s), got {len(value)}")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            raise SchemaError(f"{_where(path)} takes at most {schema['maxItems']} item(s), got {len(value)}")
        if "items" in schema:
            for i, item in enumerate(value):
                validate(item, schema["items"], f"{path}[{i}]")
    if isinstance(value, dict):
        props = schema.get("properties", {})
        for key in schema.get("required", ()):
            if key not in value:
                raise SchemaError(f"missing required parameter '{key}'")
        if len(value) < schema.get("minProperties", 0):
            raise SchemaError(f"{_where(path)} needs at least {schema['minProperties']} parameter(s)")
        extra = schema.get("additionalProperties", True)
        for key, item in value.items():
            sub = f"{path}.{key}" if path else key
            if key in props:
                validate(item, props[key], sub)
            elif extra is False:
                allowed = ", ".join(props) or "none"
                raise SchemaError(f"unknown parameter '{_cut(sub, 80)}' (allowed: {allowed})")
            elif isinstance(extra, dict):
                validate(item, extra, sub)


def json_type(value: Any) -> str:
    for name in ("null", "boolean", "integer", "number", "string", "array", "object"):
        if _TYPES[name](value):
            return name
    return type(value).__name__


def check_params(command: str, params: Any) -> dict:
    """The parameters of ``command`` if its schema allows them, else SchemaError."""
    schema = COMMAND_PARAMS.get(command)
    if schema is None:
        raise SchemaError(f"unknown command '{command}'")
    validate(params, schema)
    return params
