"""`handctl calibrate tactile` on an array whose LSB is not the default: the test pressures
are shares of the array's own span, the report's Pa use its LSB, the prompt names both.

The library check runs on the three-finger rig's emulated fingertip array (125 Pa per code,
0..31.9 kPa: a fixed 60 kPa level would saturate every taxel), brought up through the drivers.
"""

from __future__ import annotations

import asyncio
import io
import sys
from pathlib import Path

import numpy as np
import pytest

from handbus.calibration.load_appliers import PromptedPadPressure
from handbus.calibration.tactile_check import classify, describe
from handbus.calibration.tactile_procedure import LEVELS_PA, baseline_report, describe_baseline, level_pressures_pa
from tools_fixtures import synthetic_taxel_codes, tactile_check_with_a_stuck_taxel

THREE_FINGER = Path(__file__).resolve().parents[2] / "rigs" / "three_finger.toml"


def test_levels_are_the_same_shares_of_every_arrays_span():
    assert LEVELS_PA == level_pressures_pa(500) == (30_000.0, 60_000.0)   # the default array: unchanged
    assert level_pressures_pa(125) == (7_500.0, 15_000.0)
    for lsb in (1, 125, 500, 2000):
        light, heavy = level_pressures_pa(lsb)
        assert 0 < light < heavy < 255 * lsb and heavy == 2 * light


def test_the_report_converts_codes_with_the_arrays_lsb():
    base, light, heavy = synthetic_taxel_codes(4)     # taxel 20 stuck at code 33
    report = classify(base, [light, heavy], pressure_lsb_pa=125)
    assert report.stuck == [(20, 33)] and report.pressure_lsb_pa == 125
    np.testing.assert_allclose(report.baseline_pa, base.mean(axis=0) * 125)
    assert np.median(report.response_pa) == pytest.approx(60 * 125)
    text = describe(report)
    assert "scale: 125 Pa per code (0..31.9 kPa)" in text and "taxel 20 at code 33 (4125 Pa)" in text
    unloaded = baseline_report(base.mean(axis=0), 125)
    assert unloaded.pressure_lsb_pa == 125 and "scale: 125 Pa per code" in describe_baseline(unloaded)
    assert "scale: 500 Pa per code (0..127.5 kPa)" in describe(classify(base, [light, heavy]))


@pytest.mark.timeout(240)
def test_the_check_on_a_125_pa_fingertip_array_presses_inside_its_range():
    report = tactile_check_with_a_stuck_taxel("tactile_index", rig_path=THREE_FINGER)
    assert report.pressure_lsb_pa == 125.0
    assert report.stuck == [(50, 40)] and report.dead == [] and report.saturated == []
    # 7.5 and 15 kPa: 60 and 120 codes, so the median taxel rose by 60 codes = 7.5 kPa
    assert np.median(report.response_pa) == pytest.approx(7_500.0)
    assert "taxel 50 at code 40 (5000 Pa)" in describe(report)


def test_the_prompt_says_the_pressure_and_the_codes_of_the_arrays_lsb(monkeypatch):
    out = io.StringIO()
    monkeypatch.setattr(sys, "stdin", io.StringIO("\n\n"))
    presser = PromptedPadPressure(out)
    asyncio.run(presser.press(7_500.0, pressure_lsb_pa=125))
    asyncio.run(presser.press(30_000.0))
    prompts = out.getvalue()
    assert "about 7.5 kPa (60 codes at 125 Pa per code;" in prompts
    assert "about 30 kPa (60 codes at 500 Pa per code;" in prompts
