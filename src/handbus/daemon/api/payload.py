"""Decoding a request's payload into its parameters, with limits, before any schema check.

A request's payload is whatever a client (or an attacker) sent: any bytes, any size. The
standard library's ``json.loads`` alone answers some of them with exceptions the caller does
not expect (``RecursionError`` for deep nesting, ``ValueError`` for an integer of more than
4300 digits) or with values the handlers cannot use (``1e400`` becomes ``inf``, ``NaN`` is
accepted, a 401-digit integer overflows ``float()``). Here every such payload becomes a
``PayloadError`` with a message that says what to send instead, so the daemon answers it
with ``bad_json`` (docs/mqtt_api.md) and nothing runs.

The limits are far beyond any valid request (the largest, ``ft_calibration``, carries a
calibration file of a few kB; the deepest, ``sim_load``, is an object of an array), and
each is checked before the work it bounds: the size before decoding, integer digits and
non-finite numbers while decoding, depth and text after it (the C decoder's own recursion
guard ends a deeper payload first).
"""

from __future__ import annotations

import json
import math
from typing import Any

#: Bytes of payload (the F/T calibration text may be 20,000 characters, JSON-escaped).
MAX_PAYLOAD_BYTES = 64 * 1024
#: Levels of arrays/objects: the parameters object is level 1, a wrench array level 2.
MAX_DEPTH = 16
#: Digits of a JSON integer: 20 hold every 64-bit integer; more is no parameter of this API.
MAX_INT_DIGITS = 20


class PayloadError(ValueError):
    """The payload is not a JSON object the API can take (the reply code is ``bad_json``)."""


def _parse_int(text: str) -> int:
    digits = len(text.lstrip("-"))
    if digits > MAX_INT_DIGITS:
        raise PayloadError(f"an integer of {digits} digits (at most {MAX_INT_DIGITS}: no parameter needs more)")
    return int(text)


def _parse_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise PayloadError(f"the number {text[:40]} is out of range (at most about 1.8e308)")
    return value


def _parse_constant(name: str) -> float:
    raise PayloadError(f"{name} is not a number JSON allows (send a finite number)")


def _object(pairs: list[tuple[str, Any]]) -> dict:
    obj = dict(pairs)
    if len(obj) != len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise PayloadError(f"the key {key[:64]!r} is given twice (which one counts is not defined)")
            seen.add(key)
    return obj


_DECODER = json.JSONDecoder(object_pairs_hook=_object, parse_int=_parse_int, parse_float=_parse_float,
                            parse_constant=_parse_constant)


def _check_tree(value: Any) -> None:
    """Depth and strings of a decoded value, without recursion (the depth is not trusted yet)."""
    stack = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, (dict, list)):
            if depth > MAX_DEPTH:
                raise PayloadError(f"nested more than {MAX_DEPTH} levels deep")
            children = item.values() if isinstance(item, dict) else item
            stack.extend((child, depth + 1) for child in children if isinstance(child, (dict, list, str)))
            if isinstance(item, dict):
                stack.extend((key, depth) for key in item)
        elif isinstance(item, str):
            try:
                item.encode("utf-8")
            except UnicodeEncodeError:
                raise PayloadError("a string holds a lone UTF-16 surrogate (\\ud800..\\udfff), "
                                   "which is not text") from None


def decode_params(payload: bytes) -> dict:
    """The parameters object of a request: an empty payload is ``{}``; anything that is not
    one JSON object within the limits above raises ``PayloadError``."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise PayloadError(f"the payload is {len(payload)} bytes; at most {MAX_PAYLOAD_BYTES} are accepted")
    try:
        text = payload.decode("utf-8", errors="strict").strip()
    except UnicodeDecodeError as exc:
        raise PayloadError(f"the payload is not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    if not text:
        return {}
    try:
        value = _DECODER.decode(text)
    except json.JSONDecodeError as exc:
        raise PayloadError(f"not valid JSON ({exc})") from None
    except RecursionError:      # the C scanner's own depth guard, long before our limit is walked
        raise PayloadError(f"nested more than {MAX_DEPTH} levels deep") from None
    if not isinstance(value, dict):
        raise PayloadError(f"the parameters must be a JSON object ({{...}}), got a JSON {_kind(value)}")
    _check_tree(value)
    return value


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "string"
    return "array" if isinstance(value, list) else type(value).__name__
