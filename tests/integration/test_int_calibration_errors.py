"""A calibration file with one thing wrong, read directly and through the F/T driver's
configure() against the emulated board: the message names the file, the key and, for a
serial mismatch, both serials."""

from __future__ import annotations

import dataclasses
import math

import pytest

from handbus.devices.ft_board.errors import CalibrationMismatch
from handbus.devices.rig import RigError
from handbus.errors import ConfigError
from handbus.ft_calibration import find_calibration, load_calibration
from handbus.rig_file import load_rig
from int_fixtures import (
    edited, node_entry, reference_calibration, reference_data, reference_spec, running_rig, write_calibration,
    write_rig,
)


def load_broken(tmp_path, edit) -> str:
    path = write_calibration(tmp_path, edited(reference_calibration(), edit))
    with pytest.raises(ConfigError) as info:
        load_calibration(path)
    message = str(info.value)
    assert str(path) in message, "the message must name the file"
    return message


def test_the_unedited_copy_loads(tmp_path):
    cal = load_calibration(write_calibration(tmp_path, reference_calibration()))
    assert cal.serial == 10001 and cal.matrix.shape == (6, 6)


def test_matrix_with_five_rows(tmp_path):
    message = load_broken(tmp_path, lambda d: d["matrix"].pop())
    assert "'matrix' must be 6 x 6" in message and "(5, 6)" in message


def test_matrix_with_ragged_rows(tmp_path):
    message = load_broken(tmp_path, lambda d: d["matrix"][2].pop())
    assert "'matrix'" in message and "ragged" in message


@pytest.mark.parametrize("bad, row, column", [(math.nan, 1, 4), (math.inf, 5, 0)])
def test_matrix_with_nan_or_inf(tmp_path, bad, row, column):
    def edit(d):
        d["matrix"][row][column] = bad
    message = load_broken(tmp_path, edit)
    axis = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")[row]
    assert "NaN or infinity" in message and f"row {axis} column {column}" in message


def test_singular_matrix(tmp_path):
    def edit(d):
        d["matrix"][4] = list(d["matrix"][3])  # My row = Mx row: rank 5
    message = load_broken(tmp_path, edit)
    assert "'matrix' is singular" in message and "condition number" in message


def test_five_gain_registers(tmp_path):
    message = load_broken(tmp_path, lambda d: d["gain_registers"].pop())
    assert "'gain_registers' must be 6 integers" in message and "[200, 200, 200, 200, 200]" in message


def test_seven_excitation_offsets(tmp_path):
    message = load_broken(tmp_path, lambda d: d["excitation_offset_volts"].append(2.5))
    assert "'excitation_offset_volts' must have 6 values" in message and "(7,)" in message


def test_missing_keys_are_all_named(tmp_path):
    def edit(d):
        del d["matrix"], d["adc_bits"]
    message = load_broken(tmp_path, edit)
    assert "missing key(s)" in message and "matrix" in message and "adc_bits" in message


def test_unknown_key(tmp_path):
    message = load_broken(tmp_path, lambda d: d.update(gain_register=d["gain_registers"]))
    assert "unknown key(s) gain_register" in message


def test_serial_in_the_file_differs_from_its_name(tmp_path):
    write_calibration(tmp_path, reference_calibration(10001), name="ft_10002.toml")
    with pytest.raises(ConfigError) as info:
        find_calibration(tmp_path, 10002)
    message = str(info.value)
    assert "ft_10002.toml" in message and "named for serial 10002" in message and "serial = 10001" in message


def test_calibration_not_found_says_where_it_looked(tmp_path):
    with pytest.raises(ConfigError) as info:
        find_calibration(tmp_path, 10003)
    message = str(info.value)
    assert "serial 10003" in message and str(tmp_path / "ft_10003.toml") in message
    with pytest.raises(ConfigError) as info:
        load_calibration(tmp_path / "elsewhere.toml")
    assert str(tmp_path / "elsewhere.toml") in str(info.value) and "not found" in str(info.value)


# -- through the driver, against the emulated board ----------------------------------------
# The emulator always holds the sensors' true calibrations (the reference directory); the
# host is given another directory or file, as when the wrong files were copied to a rig PC.
async def configure_error(host_spec, node: str = "ft_right") -> str:
    async with running_rig(host_spec, emulator_spec=reference_spec(), bring_up=False) as r:
        await r.rig.wait_for_nodes()
        board = r.rig.ft(node)
        with pytest.raises(ConfigError) as info:
            await board.configure()
        assert not board.configured
        return str(info.value)


async def test_configure_with_the_file_of_another_serial(tmp_path):
    # ft_10002.toml in the host's directory actually holds sensor 10001's calibration
    write_calibration(tmp_path, reference_calibration(10001), name="ft_10002.toml")
    write_calibration(tmp_path, reference_calibration(10001))
    spec = dataclasses.replace(reference_spec(), calibration_dir=tmp_path)
    message = await configure_error(spec)
    assert "10002" in message and "10001" in message and "ft_10002.toml" in message


async def test_configure_with_an_explicit_calibration_for_another_sensor(tmp_path):
    # The rig file names the right board's calibration file explicitly, and it is the left one's.
    data = edited(reference_data(), lambda d: node_entry(d, "ft_right").update(calibration="ft_10001.toml"))
    write_calibration(tmp_path, reference_calibration(10001))
    spec = load_rig(write_rig(tmp_path, data))
    async with running_rig(spec, emulator_spec=reference_spec(), bring_up=False) as r:
        await r.rig.wait_for_nodes()
        with pytest.raises(CalibrationMismatch) as info:
            await r.rig.ft("ft_right").configure()
        message = str(info.value)
        assert "ft_right" in message and "reports serial 10002" in message and "for serial 10001" in message
        # the same failure through bring-up names the node as the rig file does
        with pytest.raises(RigError) as info:
            await r.rig.bring_up()
        assert "ft_right (ft_board, node 4)" in str(info.value) and "serial 10001" in str(info.value)


async def test_configure_without_a_calibration_for_the_board(tmp_path):
    write_calibration(tmp_path, reference_calibration(10001))  # but none for 10002
    spec = dataclasses.replace(reference_spec(), calibration_dir=tmp_path)
    message = await configure_error(spec)
    assert "serial 10002" in message and str(tmp_path / "ft_10002.toml") in message
