"""The passive decoder (handctl record --direct) and the tactile LSB: it never asks, it learns
the LSB from READ_SCALE answers it hears, and labels every row with the scale it used.

The frames are the emulated array's own (handbus.firmware_sim.tactile_array): its READ_SCALE answer
to a host's command and its image segments, fed to the decoder as a bus listener sees them.
"""

from __future__ import annotations

import can
import numpy as np
import pytest

from handbus.firmware_sim.sensor_sources import ConstantPressure
from handbus.firmware_sim.tactile_array import TactileArrayFirmware
from handbus.handctl.tools.passive_telemetry import PassiveTelemetry
from handbus.protocol.cob_id import Function, cob_id
from handbus.protocol.ft_board import FtCommand, FtResult, encode_command, encode_response
from handbus.protocol.nmt import NmtCommand, encode_nmt
from handbus.protocol.tactile_layout import TAXEL_AREA_M2, TAXEL_COUNT

NODE = 4


class Recorded:
    """An emulated array at ``lsb`` Pa per code reading an even ``pressure_pa``; the frames it
    sends are handed to the decoder, whose rows are kept."""

    def __init__(self, lsb: int, pressure_pa: float):
        self.rows: list[tuple[str, int, float, dict]] = []
        self.decoder = PassiveTelemetry(lambda *row: self.rows.append(row))
        self.node = TactileArrayFirmware("tactile", NODE, 1, ConstantPressure(np.full(TAXEL_COUNT, pressure_pa)),
                                         pressure_lsb_pa=lsb)
        self.node.attach(lambda arbitration_id, data: self.decoder.on_frame(
            can.Message(arbitration_id=arbitration_id, data=bytes(data), is_extended_id=False, timestamp=self.t)))
        self.t = 0.0
        self.node.on_wall_tick(0.0)
        self.host_sends(can.Message(arbitration_id=0, data=encode_nmt(NmtCommand.START, NODE), is_extended_id=False))
        self.command(FtCommand.START_STREAM)

    def host_sends(self, msg: can.Message) -> None:
        self.decoder.on_frame(msg)     # a listener hears the host's frames too
        self.node.on_frame(msg, 0.0)

    def command(self, command: int) -> None:
        self.host_sends(can.Message(arbitration_id=cob_id(Function.TACTILE_COMMAND, NODE),
                                    data=encode_command(command), is_extended_id=False))

    def next_image_row(self) -> dict:
        before = len(self.rows)
        while len(self.rows) == before:
            self.t += 0.001
            self.node.on_sim_step(self.t)
            assert self.t < 1.0, "no image within 1 s of simulated time"
        device, _seq, _t, values = self.rows[-1]
        assert device == f"node{NODE}"
        return values


def test_rows_use_the_default_until_a_read_scale_answer_is_heard_and_say_so():
    rec = Recorded(lsb=125, pressure_pa=10_000.0)           # 80 codes per taxel
    before = rec.next_image_row()
    assert before["lsb_source"] == "default" and before["pressure_lsb_pa"] == 500.0
    assert before["peak_pa"] == 80 * 500.0                  # what a 0.5 kPa array would mean: labelled so
    rec.command(FtCommand.READ_SCALE)                        # a host asks; the array answers 125
    after = rec.next_image_row()
    assert after["lsb_source"] == "read_scale" and after["pressure_lsb_pa"] == 125.0
    assert after["peak_pa"] == pytest.approx(10_000.0)
    assert after["total_force"] == pytest.approx(10_000.0 * TAXEL_COUNT * TAXEL_AREA_M2)
    assert rec.decoder.pressure_lsb_pa(NODE) == (125.0, "read_scale")
    assert rec.decoder.pressure_lsb_pa(NODE + 1) == (500.0, "default")   # another array: not heard


def test_answers_that_carry_no_scale_teach_nothing():
    rec = Recorded(lsb=125, pressure_pa=10_000.0)
    tactile_response = cob_id(Function.TACTILE_RESPONSE, NODE)
    ft_response = cob_id(Function.FT_RESPONSE, NODE)
    for arbitration_id, data in [
        (tactile_response, encode_response(FtCommand.READ_SCALE, FtResult.UNKNOWN_COMMAND, 0, 0)),  # older firmware
        (tactile_response, encode_response(FtCommand.READ_SERIAL, FtResult.OK, 0, 250)),           # a serial, not a scale
        (ft_response, encode_response(FtCommand.READ_SCALE, FtResult.OK, 0, 250)),                 # an F/T board's frame
        (tactile_response, b"\x08\x00"),                                                           # malformed
    ]:
        rec.decoder.on_frame(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))
    assert rec.decoder.malformed == 1
    assert rec.next_image_row()["lsb_source"] == "default"
