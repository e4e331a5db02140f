"""What `handctl plot` draws a telemetry field as: a physical quantity in SI, or a state band.

A recording holds two kinds of telemetry: the daemon's, already in SI (rad, rad/s, m, A,
N, N m), and a --direct recording's, in the wire's own units (encoder increments, per mille
of the rated current, ADC counts; handctl/tools/passive_telemetry.py). The figure a person
reads at a glance has one panel per quantity, with the unit on the axis, so wire units are
converted here:

- drives: with the factor objects of the node's EDS (0x608F increments per revolution, 0x6091
  gear, 0x6092 feed, 0x6075 rated current, 0x6076 rated torque): the defaults the emulator and
  the reference drives have (a drive reconfigured to other factors needs its own EDS in the
  rig file); a servo's position is the motor shaft's angle (rad), a table's the carriage (m);
- F/T boards: gauge counts -> wrench with the board's calibration file (the rig's
  calibration_dir, by serial) at the calibration's gain registers (the driver sets them at
  bring-up), untared: the recording has no tare;
- statuswords, modes and the daemon's state names: state bands (CiA 402 power state, mode of
  operation), never analog traces;
- counters and flags (seq, sequence, image, saturation bits, ...) and the daemon's loop and
  bus diagnostics streams are not drawn by default (--signals draws them).

Without a rig file (neither --rig nor a packaged rig of the recording's name) the node
kinds and calibrations are unknown: wire units stay as they are, labelled as such.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: (quantity, unit) of the panels, in the order they are drawn.
QUANTITIES = [("force", "N"), ("torque", "N m"), ("angle", "rad"), ("angular velocity", "rad/s"),
              ("position", "m"), ("velocity", "m/s"), ("current", "A"), ("pressure", "Pa"),
              ("centre of pressure", "m")]
#: Fields that are counters, flags or constants: not drawn unless asked for.
NOT_DRAWN = {"seq", "t", "sequence", "image", "saturation_bits", "fault", "pressure_lsb_pa", "saturated", "valid"}
#: Fields drawn as state bands.
STATE_FIELDS = {"statusword", "mode", "state"}

WRENCH = ("fx", "fy", "fz", "tx", "ty", "tz")
#: The daemon's names of the wrench's moments (telemetry.WRENCH_FIELDS).
MOMENTS = ("mx", "my", "mz")
#: The daemon's diagnostics streams: not the rig's physics, so not in the default figure
#: (`--signals loop.overruns bus.load` draws them).
DIAGNOSTIC_DEVICES = ("loop", "bus")


@dataclass
class Converted:
    device: str
    field: str                 # what the line is called in the legend (fx, position, ...)
    quantity: str              # the panel
    unit: str
    y: np.ndarray


def _drive_scales(node) -> dict[str, float]:
    """SI per wire unit of a drive from its EDS defaults: position, current, torque."""
    from handbus.devices.cia402.drive import Cia402Drive
    from handbus.devices.cia402.units import TWO_PI
    from handbus.protocol import od_index as odi

    eds = node.eds or ("ball_screw_table.eds" if node.kind == "ball_screw_table" else "servo_amp.eds")
    od = Cia402Drive._load_od(eds, node.node_id)          # as the driver finds it (a file, else packaged)
    d = lambda index, sub=0: od.get(index, sub).default      # noqa: E731
    revs_per_inc = d(odi.ENCODER_RESOLUTION, 2) / d(odi.ENCODER_RESOLUTION, 1)
    if node.kind == "ball_screw_table":
        shaft_per_motor = d(odi.GEAR_RATIO, 2) / d(odi.GEAR_RATIO, 1)
        position = revs_per_inc * shaft_per_motor * d(odi.FEED_CONSTANT, 1) * 1e-6 / d(odi.FEED_CONSTANT, 2)
    else:
        position = TWO_PI * revs_per_inc
    return {"position": position, "current": d(odi.RATED_CURRENT) * 1e-6, "torque": d(odi.RATED_TORQUE) * 1e-6}


def _wrench(spec, node, columns: dict[str, np.ndarray]) -> np.ndarray | None:
    """Untared wrench rows (n, 6) from gauge counts, or None without a calibration file."""
    from handbus.devices.ft_board.conversion import WrenchConverter
    from handbus.ft_calibration import find_calibration

    if node.serial is None or spec.calibration_dir is None:
        return None
    try:
        cal = find_calibration(spec.calibration_dir, node.serial)
    except Exception:       # noqa: BLE001 - no file or a bad one: the gauges stay counts, said on the axis
        return None
    converter = WrenchConverter(cal, cal.gain_registers)
    counts = np.column_stack([columns[f"gauge{i}"] for i in range(6)])
    return np.array([converter.wrench(row) for row in counts])


def convert(device: str, columns: dict[str, np.ndarray], spec=None) -> tuple[list[Converted], list[str]]:
    """One device's numeric columns -> the lines to draw, and the names of its state fields.
    Fields neither converted nor known are kept with their own name as the quantity."""
    node = next((n for n in spec.nodes if n.name == device), None) if spec is not None else None
    kind = node.kind if node is not None else None
    lines: list[Converted] = []
    states = [f for f in columns if f in STATE_FIELDS]
    skipped: set[str] = set()
    if "state" in states and "statusword" in states:      # the daemon's: its state name says the same
        states.remove("statusword")
        skipped.add("statusword")
    rotary = kind != "ball_screw_table"
    done: set[str] = set(skipped)
    if kind == "ft_board" and all(f"gauge{i}" in columns for i in range(6)):
        wrench = _wrench(spec, node, columns)
        if wrench is not None:
            for i, name in enumerate(WRENCH):
                lines.append(Converted(device, f"{name} (untared)", "force" if i < 3 else "torque",
                                       "N" if i < 3 else "N m", wrench[:, i]))
            done |= {f"gauge{i}" for i in range(6)}
    if kind in ("servo_amp", "ball_screw_table") and "position_inc" in columns:
        scales = _drive_scales(node)
        wire = {"position_inc": ("position", scales["position"]), "velocity_inc_s": ("velocity", scales["position"]),
                "current_permille": ("current", scales["current"]), "torque_permille": ("torque", scales["torque"])}
        for field, (name, factor) in wire.items():
            if field in columns:
                lines.append(_si(device, name, rotary, columns[field] * factor))
                done.add(field)
    for field, y in columns.items():
        if field in done or field in states or field in NOT_DRAWN:
            continue
        if field in ("position", "velocity", "current", "torque") and kind in ("servo_amp", "ball_screw_table", None):
            lines.append(_si(device, field, rotary, y))
        elif field in WRENCH or field in MOMENTS:
            lines.append(Converted(device, field, "force" if field.startswith("f") else "torque",
                                   "N" if field.startswith("f") else "N m", y))
        elif field == "total_force":
            lines.append(Converted(device, "total force", "force", "N", y))
        elif field in ("cop_x", "cop_y"):
            lines.append(Converted(device, field, "centre of pressure", "m", y))
        elif field == "peak_pa":
            lines.append(Converted(device, "peak", "pressure", "Pa", y))
        else:
            lines.append(Converted(device, field, _wire_quantity(field), _wire_unit(field), y))
    return lines, states


def _si(device: str, field: str, rotary: bool, y: np.ndarray) -> Converted:
    quantity, unit = {
        "position": ("angle", "rad") if rotary else ("position", "m"),
        "velocity": ("angular velocity", "rad/s") if rotary else ("velocity", "m/s"),
        "current": ("current", "A"), "torque": ("torque", "N m")}[field]
    return Converted(device, field, quantity, unit, y)


def _wire_quantity(field: str) -> str:
    return {"position_inc": "position (wire)", "velocity_inc_s": "velocity (wire)",
            "current_permille": "current (wire)", "torque_permille": "torque (wire)"}.get(
        field, "F/T gauges (no calibration)" if field.startswith("gauge") else field)


def _wire_unit(field: str) -> str:
    if field.startswith("gauge"):
        return "ADC counts"
    return {"position_inc": "increments", "velocity_inc_s": "increments/s", "current_permille": "per mille",
            "torque_permille": "per mille"}.get(field, "")


def state_names(field: str, values) -> list[str]:
    """Names of the states a state field's values stand for (a band per run of one name)."""
    from handbus.protocol.cia402 import Mode, decode_state

    if field == "statusword":
        out = []
        for v in values:
            try:
                out.append(decode_state(int(v)).name.replace("_", " ").lower())
            except (ValueError, TypeError):
                out.append("?")
        return out
    if field == "mode":
        names = {m.value: m.name.replace("_", " ").lower() for m in Mode}
        return [names.get(int(v), f"mode {int(v)}") if v == v else "?" for v in values]
    return [str(v).replace("_", " ").lower() for v in values]
