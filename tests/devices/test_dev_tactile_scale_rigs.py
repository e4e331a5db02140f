"""Each tactile array's pressure LSB (READ_SCALE) through a real emulator and Rig bring-up.

The rig file's [sim] table sets the emulated array's LSB (handbus.firmware_sim.assembly); the host
never reads it: the driver learns it from the array at bring-up (Rig.bring_up ->
TactileArray.configure -> READ_SCALE). So a rig whose arrays differ, fed the same even test
pressure, must read the same Pa on each, from different codes.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import can
import numpy as np
import pytest

from handbus.firmware_sim.assembly import build_emulated_rig
from handbus.firmware_sim.world.test_loads import PadTestPressure
from handbus.experiments.runner import open_rig
from handbus.errors import ConfigError
from handbus.protocol.tactile_layout import PRESSURE_LSB_PA, TAXEL_AREA_M2, TAXEL_COUNT
from handbus.rig_file import load_rig

RIGS = Path(__file__).resolve().parents[2] / "rigs"
THREE_FINGER = RIGS / "three_finger.toml"
SAFETY_STEPS = 400  # a bound on lock-step periods waited for an image, never a timing claim


def reference_copy(tmp_path: Path, left_sim: str) -> Path:
    """rigs/reference.toml with tactile_left's sim table replaced (calibration dir kept absolute)."""
    text = (RIGS / "reference.toml").read_text()
    text = text.replace('calibration_dir = "calibration"', f'calibration_dir = "{RIGS / "calibration"}"')
    assert text.count('sim = { pad = "pad_left" }') == 1
    path = tmp_path / "reference_fine_left.toml"
    path.write_text(text.replace('sim = { pad = "pad_left" }', left_sim))
    return path


async def image_after(emu, name: str, counter_after: int | None = None):
    """The first whole image of ``name`` whose counter differs from ``counter_after``, stepping lock-step."""
    array = emu.tactile(name)
    for _ in range(SAFETY_STEPS):
        await emu.step()
        latest = array.latest
        if latest is not None and latest.counter != counter_after:
            return latest
    raise AssertionError(f"{name}: no new image in {SAFETY_STEPS} periods")


def press_evenly(emu, name: str, pressure_pa: float) -> None:
    firmware = emu.host.node(name)
    firmware.source = PadTestPressure(firmware.source)
    firmware.source.pressure_pa = pressure_pa


@pytest.mark.timeout(120)
def test_reference_rig_arrays_report_the_default_half_kpa():
    async def scenario():
        emu = await open_rig()
        try:
            for name in ("tactile_left", "tactile_right"):
                assert emu.host.node(name).pressure_lsb_pa == 500
                assert emu.tactile(name).pressure_lsb_pa == PRESSURE_LSB_PA == 500.0
                assert emu.tactile(name).serial == emu.spec.node(name).serial
        finally:
            await emu.close()

    asyncio.run(scenario())


@pytest.mark.timeout(120)
def test_arrays_of_different_lsb_read_the_same_pressure_from_different_codes(tmp_path):
    rig = reference_copy(tmp_path, 'sim = { pad = "pad_left", pressure_lsb_pa = 125 }')

    async def scenario():
        emu = await open_rig(rig_path=rig)
        try:
            left, right = emu.tactile("tactile_left"), emu.tactile("tactile_right")
            assert (left.pressure_lsb_pa, right.pressure_lsb_pa) == (125.0, 500.0)   # asked, not configured
            stale = {n: emu.tactile(n).latest.counter if emu.tactile(n).latest else None
                     for n in ("tactile_left", "tactile_right")}
            for name in ("tactile_left", "tactile_right"):
                press_evenly(emu, name, 10_000.0)
            # the image after the next one: the next may have been scanned before the press
            first = {n: await image_after(emu, n, stale[n]) for n in stale}
            images = {n: await image_after(emu, n, first[n].counter) for n in stale}
            codes = {n: np.frombuffer(images[n].codes, np.uint8) for n in images}
            np.testing.assert_array_equal(codes["tactile_left"], np.full(TAXEL_COUNT, 80))    # 10 kPa / 125 Pa
            np.testing.assert_array_equal(codes["tactile_right"], np.full(TAXEL_COUNT, 20))   # 10 kPa / 500 Pa
            for image in images.values():
                np.testing.assert_allclose(image.pressure, np.full(TAXEL_COUNT, 10_000.0))
                assert image.total_force == pytest.approx(10_000.0 * TAXEL_COUNT * TAXEL_AREA_M2)
        finally:
            await emu.close()

    asyncio.run(scenario())


@pytest.mark.timeout(240)
def test_three_finger_rig_arrays_report_125_pa_and_convert_with_it():
    async def scenario():
        emu = await open_rig(rig_path=THREE_FINGER, period_s=None, world_options={"object_shape": "cylinder"})
        try:
            names = [n.name for n in emu.spec.nodes_of("tactile_array")]
            assert names == ["tactile_thumb", "tactile_index", "tactile_middle"]
            for name in names:
                assert emu.host.node(name).pressure_lsb_pa == 125
                assert emu.tactile(name).pressure_lsb_pa == 125.0
                assert emu.tactile(name).pressure_range_pa == pytest.approx(31_875.0)
            # 30 kPa: inside the 31.9 kPa range, 240 codes (at 500 Pa it would have been 60)
            latest = emu.tactile("tactile_index").latest
            press_evenly(emu, "tactile_index", 30_000.0)
            first = await image_after(emu, "tactile_index", latest.counter if latest else None)
            image = await image_after(emu, "tactile_index", first.counter)
            assert set(np.frombuffer(image.codes, np.uint8).tolist()) == {240}
            np.testing.assert_allclose(image.pressure, 30_000.0)
        finally:
            await emu.close()

    asyncio.run(scenario())


@pytest.mark.parametrize("bad", ["0", "125.5", "70000", '"125"'])
def test_a_rig_file_lsb_the_array_cannot_report_is_a_config_error(tmp_path, bad):
    spec = load_rig(reference_copy(tmp_path, f'sim = {{ pad = "pad_left", pressure_lsb_pa = {bad} }}'))
    bus = can.Bus(interface="virtual", channel=f"test-lsb-{tmp_path.name}")
    try:
        with pytest.raises(ConfigError, match=r"node 'tactile_left' \[sim\]: .*pressure_lsb_pa must be a whole "
                                              r"number of Pa in 1\.\.65535") as info:
            build_emulated_rig(spec, bus=bus)
        assert str(spec.source) in str(info.value)
    finally:
        bus.shutdown()
