"""tactile_capture converts with the array's own LSB (READ_SCALE), not the 0.5 kPa default.

The real command layer of a Daemon object serving an emulated rig brought up in this
process (no MQTT, no hand-sim child: a daemon process always runs rigs/reference.toml in
tests/daemon, whose arrays are 0.5 kPa; test_daemon_tactile_capture.py covers that one
through the broker). The rig is the reference rig with tactile_left built at 125 Pa per code.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
import pytest

from handbus.firmware_sim.world.test_loads import PadTestPressure
from handbus.daemon.api import schema
from handbus.calibration.tactile_procedure import DaemonImages
from handbus.experiments.runner import open_rig
from handbus.daemon.daemon import Daemon, DaemonOptions

RIGS = Path(__file__).resolve().parents[2] / "rigs"


def fine_left_rig(tmp_path: Path) -> Path:
    text = (RIGS / "reference.toml").read_text()
    text = text.replace('calibration_dir = "calibration"', f'calibration_dir = "{RIGS / "calibration"}"')
    assert text.count('sim = { pad = "pad_left" }') == 1
    path = tmp_path / "reference_fine_left.toml"
    path.write_text(text.replace('sim = { pad = "pad_left" }', 'sim = { pad = "pad_left", pressure_lsb_pa = 125 }'))
    return path


class InProcessDaemonClient:
    """What DaemonImages needs of a daemon client (``request`` -> the result), answered by the
    Daemon's real command handlers."""

    def __init__(self, daemon: Daemon):
        self._daemon = daemon

    async def request(self, command: str, params: dict, *, timeout_s: float) -> dict:
        reply = await asyncio.wait_for(self._daemon.commands.handle(command, json.dumps(params).encode()), timeout_s)
        schema.validate(reply, schema.REPLY)
        assert reply["ok"], reply
        return reply["result"]


@pytest.mark.timeout(180)
def test_tactile_capture_reports_and_uses_each_arrays_lsb(tmp_path):
    rig_path = fine_left_rig(tmp_path)

    async def scenario():
        emu = await open_rig(rig_path=rig_path)
        try:
            daemon = Daemon(DaemonOptions(rig_path=rig_path, sim=True))
            daemon.rig = emu.rig
            daemon.state.rig_up()
            for name in ("tactile_left", "tactile_right"):
                firmware = emu.host.node(name)
                firmware.source = PadTestPressure(firmware.source)
                firmware.source.pressure_pa = 20_000.0       # 160 codes at 125 Pa, 40 at 500 Pa
            client = InProcessDaemonClient(daemon)
            async with emu.rig.ticking():
                left = await client.request("tactile_capture", {"device": "tactile_left", "images": 3}, timeout_s=60)
                right = await client.request("tactile_capture", {"device": "tactile_right", "images": 3}, timeout_s=60)
                # the calibration tool through a daemon gets codes back with the daemon's LSB
                images = DaemonImages(client, "tactile_left")
                codes = await images.mean_codes(3)
            return left, right, images.pressure_lsb_pa, codes
        finally:
            await emu.close()

    left, right, tool_lsb, codes = asyncio.run(scenario())
    assert (left["pressure_lsb_pa"], right["pressure_lsb_pa"]) == (125.0, 500.0)
    # the same 20 kPa on both pads: the same Pa from 160 and 40 codes
    np.testing.assert_allclose(left["mean"], 20_000.0)
    np.testing.assert_allclose(right["mean"], 20_000.0)
    assert left["saturated"] == [] == right["saturated"]
    assert tool_lsb == 125.0
    np.testing.assert_allclose(codes, 160.0)
