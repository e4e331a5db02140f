"""The time series ``handctl plot`` draws, from a recording's telemetry or from a raw log.

Telemetry (a recording directory, one device's part directory, or a .parquet file):
signals are ``device.field`` (``ft_left.fx``, ``gripper.velocity``); the default is every
numeric field of every device except ``seq``. Time is the rows' ``t`` (rig time).

A raw log (.blf, .asc, ... anything can.LogReader reads) is decoded with the protocol's
definitions (hand.dbc, the drives' EDS PDO mapping; see bus_dictionary): signals are
``MESSAGE.Signal`` for every node that sent MESSAGE (``FT_SAMPLE_A.Gauge0``) or
``MESSAGE@NODE.Signal`` for one node, by id or rig-file name (``TPDO1@gripper.Velocity actual
value``). The default is the multi-bit signals of the F/T samples and the drives' TPDOs.
Time is seconds since the log's first frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from handbus.protocol.cob_id import FUNCTION_OF, Function
from handbus.handctl.tools.bus_dictionary import DBC_FUNCTIONS, BusDictionary

__all__ = ["Series", "UnknownSignal", "telemetry_series", "raw_log_series"]

#: Messages a raw-log plot shows by default, and signals that are counters, not quantities.
_DEFAULT_MESSAGES = ("FT_SAMPLE_A", "FT_SAMPLE_B", "TPDO1", "TPDO2")
_COUNTERS = {"Sequence", "ImageCounter", "SegmentIndex", "Statusword", "Modes of operation display"}


class UnknownSignal(ValueError):
    """A requested signal is not in the data; the message lists what is."""


@dataclass
class Series:
    name: str
    group: str                      # one subplot per group
    t: np.ndarray
    y: np.ndarray
    unit: str = ""


@dataclass
class _Acc:
    t: list = field(default_factory=list)
    y: list = field(default_factory=list)


def _unknown(requested: list[str], available: list[str]) -> UnknownSignal:
    shown = ", ".join(available[:40]) + (" ..." if len(available) > 40 else "")
    return UnknownSignal(f"unknown signal(s) {', '.join(requested)}; available: {shown or 'none'}")


def telemetry_series(tables: dict, signals: list[str] | None) -> list[Series]:
    """Series of ``device.field`` from {device: pyarrow.Table}."""
    import pyarrow as pa

    numeric: dict[str, tuple[str, str]] = {}
    for device, table in tables.items():
        for name in table.column_names:
            typ = table.schema.field(name).type
            if name in ("seq", "t"):
                continue
            if pa.types.is_integer(typ) or pa.types.is_floating(typ) or pa.types.is_boolean(typ):
                numeric[f"{device}.{name}"] = (device, name)
    if signals:
        missing = [s for s in signals if s not in numeric]
        if missing:
            raise _unknown(missing, sorted(numeric))
        chosen = signals
    else:
        chosen = [k for k in numeric if not pa.types.is_boolean(
            tables[numeric[k][0]].schema.field(numeric[k][1]).type)]
    out = []
    for key in chosen:
        device, name = numeric[key]
        table = tables[device]
        t = np.asarray(table.column("t").to_numpy(zero_copy_only=False), dtype=float)
        y = np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=float)
        out.append(Series(key, device, t, y))
    return out


def _parse_raw_signal(text: str, names: BusDictionary, spec) -> tuple[str, int | None, str]:
    head, dot, signal = text.partition(".")
    if not dot or not signal:
        raise UnknownSignal(f"signal {text!r}: write MESSAGE.Signal or MESSAGE@NODE.Signal (FT_SAMPLE_A.Gauge0)")
    message, at, node_text = head.partition("@")
    node = None
    if at:
        if node_text.isdigit():
            node = int(node_text)
        elif spec is not None and any(n.name == node_text for n in spec.nodes):
            node = spec.node(node_text).node_id
        else:
            raise UnknownSignal(f"signal {text!r}: node {node_text!r} is neither a node id nor a node of the rig file")
    return message, node, signal


def raw_log_series(messages, signals: list[str] | None, spec=None) -> list[Series]:
    """Decode ``messages`` (an iterable of can.Message) into the requested series."""
    names = BusDictionary(spec)
    wanted: dict[str, set[str] | None] = {}     # message -> signals (None: defaults)
    node_filter: dict[tuple[str, str], int | None] = {}
    if signals:
        for text in signals:
            message, node, signal = _parse_raw_signal(text, names, spec)
            if signal not in names.signals(message):
                known = [f"{m}.{s}" for m in (f.name for f in Function) for s in names.signals(m)]
                raise _unknown([text], known)
            wanted.setdefault(message, set()).add(signal)
            node_filter[(message, signal)] = node
    else:
        for message in _DEFAULT_MESSAGES:
            wanted[message] = None
    acc: dict[tuple[str, int, str], _Acc] = {}
    t0 = None
    for msg in messages:
        if msg.is_error_frame or msg.is_extended_id:
            continue
        entry = FUNCTION_OF.get(msg.arbitration_id)
        if entry is None:
            continue
        message = entry[0].name
        if message not in wanted:
            continue
        if t0 is None:
            t0 = msg.timestamp
        values = names.decode(msg)
        chosen = wanted[message]
        for signal, value in values.items():
            if chosen is None:
                if signal in _COUNTERS or (entry[0] in DBC_FUNCTIONS and _is_flag(message, signal)):
                    continue
            elif signal not in chosen:
                continue
            else:
                only = node_filter.get((message, signal))
                if only is not None and only != entry[1]:
                    continue
            a = acc.setdefault((message, entry[1], signal), _Acc())
            a.t.append(msg.timestamp - t0)
            a.y.append(float(value))
    out = []
    for (message, node, signal), a in sorted(acc.items()):
        label = f"{message}@{names.node_name(node)}.{signal}"
        out.append(Series(label, f"{message} {names.node_name(node)}", np.asarray(a.t), np.asarray(a.y)))
    return out


def _is_flag(message: str, signal: str) -> bool:
    from handbus.handctl.tools.bus_dictionary import _dbc

    return _dbc().get_message_by_name(message).get_signal_by_name(signal).length == 1
