"""`handctl plot`'s default figure of a recording (issue 13, section 3): one panel per
physical quantity in SI with the unit on the axis, device names, statuswords and modes as
state bands, the whole recording on the time axis, legends outside the data, the title
clear of the panels. Tables in the columns a --direct recording writes (wire units), with
values whose SI meaning is known."""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pytest

from handbus.handctl.tools.plot_figure import telemetry_figure
from handbus.handctl.tools.plot_units import convert, state_names
from handbus.protocol import od_index as odi
from handbus.protocol.eds import packaged_eds
from handbus.rig_file import load_rig

SPEC = load_rig("reference")
T = np.arange(0.0, 2.0, 0.002)


def _eds_default(index, sub=0):
    return packaged_eds("servo_amp.eds", 1).get(index, sub).default


def _drive_table(t0: float = 0.0) -> pa.Table:
    increments = _eds_default(odi.ENCODER_RESOLUTION, 1)
    statusword = np.where(T < 1.0, 0x0240, 0x0237)        # switch on disabled, then operation enabled
    return pa.table({"seq": np.arange(T.size), "t": T + t0, "statusword": statusword.astype(np.int64),
                     "mode": np.where(T < 1.0, 0, 9).astype(np.int64),
                     "velocity_inc_s": np.full(T.size, increments, dtype=np.int64),     # one revolution per s
                     "position_inc": (T * increments).astype(np.int64),
                     "current_permille": np.full(T.size, 500, dtype=np.int64),
                     "torque_permille": np.zeros(T.size, dtype=np.int64)})


def test_a_drives_wire_units_become_si_with_its_eds_factors():
    columns = {name: np.asarray(_drive_table().column(name).to_numpy(), dtype=float) for name in
               ("position_inc", "velocity_inc_s", "current_permille", "statusword", "mode")}
    lines, states = convert("gripper", columns, SPEC)
    by = {line.field: line for line in lines}
    assert (by["velocity"].quantity, by["velocity"].unit) == ("angular velocity", "rad/s")
    assert by["velocity"].y[0] == pytest.approx(2 * math.pi)
    assert (by["position"].quantity, by["position"].unit) == ("angle", "rad")
    assert (by["current"].unit, by["current"].y[0]) == ("A", pytest.approx(0.5 * _eds_default(odi.RATED_CURRENT) / 1000))
    assert set(states) == {"statusword", "mode"}
    assert state_names("statusword", [0x0240, 0x0237]) == ["switch on disabled", "operation enabled"]
    assert state_names("mode", [9])[0] == "cyclic sync velocity"


def test_the_figure_has_one_panel_per_quantity_bands_for_states_and_nothing_covered(tmp_path):
    tactile = pa.table({"seq": np.arange(50), "t": np.linspace(0.5, 2.5, 50), "total_force": np.linspace(0, 2, 50),
                        "cop_x": np.zeros(50), "cop_y": np.zeros(50), "peak_pa": np.full(50, 1e3),
                        "image": np.arange(50), "pressure_lsb_pa": np.full(50, 500.0)})
    drawn = telemetry_figure({"gripper": _drive_table(), "tactile_left": tactile}, SPEC, tmp_path / "f.png", "rec")
    assert (tmp_path / "f.png").stat().st_size > 10_000
    assert drawn["panels"] == ["force [N]", "torque [N m]", "angle [rad]", "angular velocity [rad/s]", "current [A]",
                               "pressure [Pa]", "centre of pressure [m]", "states"]
    assert drawn["legends"][1] == ["gripper"] and drawn["legends"][0] == ["tactile_left"]     # names, not nodes
    assert set(drawn["legends"][-1]) == {"switch on disabled", "operation enabled", "cyclic sync velocity", "none"}
    assert drawn["xlim"] == drawn["span"] == (0.0, 2.5)          # the whole recording, both devices
    assert drawn["legends_outside"] and drawn["title_clear"]


def test_a_daemon_recording_in_si_keeps_its_units_and_leaves_the_diagnostics_out(tmp_path):
    n = 100
    t = np.linspace(0.0, 1.0, n)
    ft = pa.table({"seq": np.arange(n), "t": t, **{k: np.full(n, 0.5) for k in ("fx", "fy", "fz", "mx", "my", "mz")},
                   "saturated": np.zeros(n, dtype=bool), "valid": np.ones(n, dtype=bool)})
    drive = pa.table({"seq": np.arange(n), "t": t, "position": t, "velocity": np.ones(n), "current": np.zeros(n),
                      "statusword": np.full(n, 0x0237), "state": ["OPERATION_ENABLED"] * n})
    loop = pa.table({"seq": np.arange(n), "t": t, "iterations": np.arange(n), "overruns": np.zeros(n)})
    drawn = telemetry_figure({"ft_left": ft, "gripper": drive, "loop": loop}, SPEC, tmp_path / "d.png", "d")
    assert drawn["panels"] == ["force [N]", "torque [N m]", "angle [rad]", "angular velocity [rad/s]",
                               "current [A]", "states"]
    assert drawn["legends"][1] == ["ft_left mx", "ft_left my", "ft_left mz"]
    assert drawn["legends"][-1] == ["operation enabled"]
    assert drawn["panels"].count("states") == 1
