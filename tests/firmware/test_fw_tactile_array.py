"""Emulated tactile array: 38.8 Hz image grid, segment layout, quantisation, commands, faults."""

import can
import cantools
import numpy as np
import pytest

from handbus.firmware_sim.sensor_sources import ConstantPressure, FunctionPressure, WorldPressure
from handbus.firmware_sim.tactile_array import TactileArrayFirmware
from handbus.protocol import definition_path
from handbus.protocol.ft_board import FtCommand, FtResult, decode_response, encode_command
from handbus.protocol.nmt import NmtCommand, NmtState, encode_nmt
from handbus.protocol.tactile import decode_segment
from handbus.protocol.tactile_layout import FRAME_RATE_HZ, PRESSURE_LSB_PA, TAXEL_COUNT

NODE = 2
SEGMENT_ID, COMMAND_ID, RESPONSE_ID = 0x140 + NODE, 0x6C0 + NODE, 0x6E0 + NODE
RAMP_PA = np.arange(TAXEL_COUNT) * PRESSURE_LSB_PA  # taxel i reads code i


class Array:
    """A booted array with its transmitted frames captured; NMT-operational and streaming by default.

    nmt() and send() are test_fw_ft_commands.Board's, over the tactile array's ids and with
    the wall time each frame was sent at (the tactile tests time the image stream)."""

    def __init__(self, source=None, *, noise_pa=0.0, seed=5, serial=77, operational=True, stream=True, **options):
        self.frames: list[tuple[int, bytes, float]] = []
        self.sim_time = 0.0
        self.node = TactileArrayFirmware("tactile_left", NODE, serial, ConstantPressure(RAMP_PA) if source is None else source,
                                         noise_pa=noise_pa, seed=seed, **options)
        self.node.attach(lambda arbitration_id, data: self.frames.append((arbitration_id, bytes(data), self.sim_time)))
        self.node.on_wall_tick(0.0)
        if operational:
            self.nmt(NmtCommand.START)
        if stream:
            self.ask(FtCommand.START_STREAM)
        self.frames.clear()

    def nmt(self, command):
        self.node.on_frame(can.Message(arbitration_id=0, data=encode_nmt(command, NODE), is_extended_id=False), 0.0)

    def send(self, command, argument=0, value=0, *, data=None):
        self.frames.clear()
        payload = encode_command(command, argument, value) if data is None else data
        self.node.on_frame(can.Message(arbitration_id=COMMAND_ID, data=payload, is_extended_id=False), 0.0)
        return [decode_response(d) for i, d, _ in self.frames if i == RESPONSE_ID]

    def ask(self, command, argument=0, value=0):
        (response,) = self.send(command, argument, value)
        assert (response.command, response.argument) == (command, argument)
        return FtResult(response.result), response.value

    def run(self, seconds, dt=0.001):
        start = self.sim_time
        for k in range(1, round(seconds / dt) + 1):
            self.sim_time = start + k * dt
            self.node.on_sim_step(self.sim_time)

    def images(self):
        """[(image counter, 86 codes, sim time sent)], checking each image is 15 ordered segments."""
        segments = [(decode_segment(d), t) for i, d, t in self.frames if i == SEGMENT_ID]
        assert len(segments) % 15 == 0
        out = []
        for n in range(0, len(segments), 15):
            group = segments[n:n + 15]
            assert [s.index for s, _ in group] == list(range(15))
            assert len({s.image_counter for s, _ in group}) == 1
            assert len({t for _, t in group}) == 1
            codes = b"".join(s.taxels for s, _ in group)
            assert codes[TAXEL_COUNT:] == b"\x00\x00\x00\x00"  # segment 14 pads taxels 84-85
            out.append((group[0][0].image_counter, np.frombuffer(codes[:TAXEL_COUNT], dtype=np.uint8), group[0][1]))
        return out


# -- the image clock ------------------------------------------------------------------------
def test_388_images_in_10_simulated_seconds_on_the_exact_grid():
    array = Array()
    array.run(10.0)
    images = array.images()
    assert len(images) == 388
    sent_at = np.array([t for _, _, t in images])
    instants = np.arange(1, 389) / FRAME_RATE_HZ
    # each image leaves on the first 1 ms step at or after its instant k/38.8: no drift
    assert np.all(sent_at >= instants - 1e-9)
    assert np.all(sent_at - instants < 0.001)
    assert [c for c, _, _ in images] == [k % 256 for k in range(388)]


def test_grid_holds_with_float_accumulated_time_and_coarse_steps():
    array = Array()
    t = 0.0
    for _ in range(5000):  # 10 s in 2 ms steps, time summed the way a physics loop does
        t += 0.002
        array.sim_time = t
        array.node.on_sim_step(t)
    assert len(array.images()) == 388


def test_lock_step_substeps_give_the_same_images_as_free_running():
    def images(period, substeps):
        array = Array(FunctionPressure(lambda t: np.full(TAXEL_COUNT, 1e5 * t)))
        for k in range(1, round(2.0 / period) + 1):
            for s in range(1, substeps + 1):
                array.sim_time = (k - 1) * period + s * period / substeps
                array.node.on_sim_step(array.sim_time)
            array.node.on_sync(k % 240 + 1, k * period)  # the array ignores SYNC
        return [(c, codes.tolist()) for c, codes, _ in array.images()]
    assert images(0.001, 1) == images(0.005, 5)


def test_world_reset_to_an_earlier_time_restarts_the_grid_without_a_burst():
    array = Array()
    array.run(1.0)
    first = len(array.images())
    array.sim_time = 0.0  # the world was reset
    array.run(1.0)
    assert first == 38 and len(array.images()) - first == 38


def test_no_images_without_stream_or_outside_operational():
    array = Array(stream=False)
    array.run(1.0)
    assert array.images() == []
    array.ask(FtCommand.START_STREAM)
    array.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    array.frames.clear()
    array.run(1.0)
    assert array.images() == []
    array.nmt(NmtCommand.START)
    array.run(1.0)
    assert len(array.images()) in (38, 39)
    array.send(FtCommand.STOP_STREAM)
    array.frames.clear()
    array.run(1.0)
    assert array.images() == []


def test_powered_off_array_sends_nothing():
    array = Array()
    array.node.power(False)
    array.run(0.5)
    array.node.on_wall_tick(1.0)
    assert array.frames == []


# -- image content --------------------------------------------------------------------------
def test_segments_carry_taxel_index_segment_times_6_plus_slot():
    array = Array()
    array.run(0.03)
    (_, codes, _), = array.images()
    np.testing.assert_array_equal(codes, np.arange(TAXEL_COUNT))


def test_pressure_is_rounded_to_lsb_codes_and_clipped():
    lsb = PRESSURE_LSB_PA
    pressure = np.zeros(TAXEL_COUNT)
    pressure[:6] = [-5000.0, 0.499 * lsb, 0.501 * lsb, 1.499 * lsb, 254 * lsb + 0.55 * lsb, 1e7]
    array = Array(ConstantPressure(pressure))
    array.run(0.03)
    (_, codes, _), = array.images()
    np.testing.assert_array_equal(codes[:6], [0, 0, 1, 1, 255, 255])


def test_noise_is_reproducible_by_seed():
    def codes(seed):
        array = Array(ConstantPressure(25 * PRESSURE_LSB_PA), noise_pa=0.75 * PRESSURE_LSB_PA, seed=seed)
        array.run(0.5)
        return np.array([c for _, c, _ in array.images()])
    first, again, other = codes(1), codes(1), codes(2)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    assert abs(first.mean() - 25) < 0.5 and first.std() > 0.3


def test_world_pressure_reads_the_bound_pad():
    class World:
        asked = []

        def tactile_pressure(self, pad):
            self.asked.append(pad)
            return np.full(TAXEL_COUNT, 10_000.0)
    world = World()
    array = Array(WorldPressure(world, "left_pad"))
    array.run(0.06)
    assert world.asked == ["left_pad", "left_pad"]
    assert all(np.all(c == round(10_000.0 / PRESSURE_LSB_PA)) for _, c, _ in array.images())


def test_segments_decode_identically_with_cantools():
    dbc = cantools.database.load_file(str(definition_path("hand.dbc")))
    array = Array()
    array.run(0.03)
    decoded = [dbc.decode_message(i - NODE, d) for i, d, _ in array.frames if i == SEGMENT_ID]
    assert [m["SegmentIndex"] for m in decoded] == list(range(15))
    pressures = [m[f"Taxel{slot}"] for m in decoded for slot in range(6)][:TAXEL_COUNT]
    np.testing.assert_allclose(pressures, RAMP_PA)


# -- commands -------------------------------------------------------------------------------
def test_read_serial_and_status():
    array = Array(serial=0xCAFE, stream=False)
    assert array.ask(FtCommand.READ_SERIAL) == (FtResult.OK, 0xCAFE)
    assert array.ask(FtCommand.READ_STATUS) == (FtResult.OK, 0)
    assert array.ask(FtCommand.START_STREAM) == (FtResult.OK, 1)
    assert array.ask(FtCommand.READ_STATUS) == (FtResult.OK, 1)
    assert array.ask(FtCommand.STOP_STREAM) == (FtResult.OK, 0)


def test_read_scale_answers_the_default_lsb_in_whole_pa():
    assert Array(stream=False).ask(FtCommand.READ_SCALE) == (FtResult.OK, 500)
    assert PRESSURE_LSB_PA == 500


@pytest.mark.parametrize("lsb", [1, 125, 65535, 125.0])
def test_read_scale_answers_the_configured_lsb(lsb):
    array = Array(stream=False, pressure_lsb_pa=lsb)
    assert array.ask(FtCommand.READ_SCALE) == (FtResult.OK, int(lsb))
    array.ask(FtCommand.START_STREAM)
    assert array.ask(FtCommand.READ_SCALE) == (FtResult.OK, int(lsb))   # also while streaming


def test_a_finer_lsb_quantises_finer_and_saturates_sooner():
    lsb = 125
    pressure = np.zeros(TAXEL_COUNT)
    # 0.49 / 0.51 LSB round to 0 / 1; 10 kPa is 80 codes at 125 Pa (20 at 500 Pa);
    # 31.875 kPa is the top code 255; 40 kPa (inside the 500 Pa range) saturates.
    pressure[:6] = [0.49 * lsb, 0.51 * lsb, 10_000.0, 254.4 * lsb, 31_875.0, 40_000.0]
    fine = Array(ConstantPressure(pressure), pressure_lsb_pa=lsb)
    coarse = Array(ConstantPressure(pressure))
    fine.run(0.03)
    coarse.run(0.03)
    (_, fine_codes, _), = fine.images()
    (_, coarse_codes, _), = coarse.images()
    np.testing.assert_array_equal(fine_codes[:6], [0, 1, 80, 254, 255, 255])
    np.testing.assert_array_equal(coarse_codes[:6], [0, 0, 20, 64, 64, 80])


def test_quantise_uses_the_lsb_with_noise_and_faults():
    array = Array(pressure_lsb_pa=250, noise_pa=0.0)
    array.node.dead_taxels([1])
    codes = np.frombuffer(array.node.quantise(np.full(TAXEL_COUNT, 5_000.0)), np.uint8)
    assert codes[0] == 20 and codes[1] == 0


@pytest.mark.parametrize("bad", [0, -125, 65536, 125.5, float("nan"), float("inf"), "125", None, True])
def test_an_lsb_that_read_scale_cannot_carry_is_refused(bad):
    with pytest.raises(ValueError, match=r"pressure_lsb_pa must be a whole number of Pa in 1\.\.65535"):
        TactileArrayFirmware("tactile_left", NODE, 1, ConstantPressure(0.0), pressure_lsb_pa=bad)


def test_start_stream_in_sync_mode_is_out_of_range():
    array = Array(stream=False)
    assert array.ask(FtCommand.START_STREAM, 1)[0] == FtResult.VALUE_OUT_OF_RANGE
    assert not array.node.streaming


@pytest.mark.parametrize("command", [FtCommand.SET_RATE, FtCommand.READ_GAIN, FtCommand.WRITE_GAIN, 0x00, 0x99])
def test_commands_the_array_does_not_know(command):
    assert Array().ask(command, 0, 100)[0] == FtResult.UNKNOWN_COMMAND


def test_wrong_dlc_is_counted_and_ignored():
    array = Array()
    assert array.send(0, data=b"\x06\x00") == []
    assert array.node.malformed_frames == 1
    assert array.ask(FtCommand.READ_SERIAL) == (FtResult.OK, 77)


def test_commands_in_pre_operational_but_not_stopped():
    array = Array(operational=False, stream=False)
    assert array.node.nmt_state == NmtState.PRE_OPERATIONAL
    assert array.ask(FtCommand.READ_SERIAL)[0] == FtResult.OK
    array.nmt(NmtCommand.STOP)
    assert array.send(FtCommand.READ_SERIAL) == []
    assert array.node.ignored_commands == 1


def test_reset_stops_the_stream_and_restarts_the_image_counter():
    array = Array()
    array.run(0.1)
    assert array.node.image_counter == 3
    array.nmt(NmtCommand.RESET_NODE)
    assert array.ask(FtCommand.READ_STATUS) == (FtResult.OK, 0)
    array.nmt(NmtCommand.START)
    array.ask(FtCommand.START_STREAM)
    array.frames.clear()
    array.run(0.05)
    assert [c for c, _, _ in array.images()] == [0, 1]


# -- fault hooks ----------------------------------------------------------------------------
def test_stuck_array_repeats_the_last_image():
    source = ConstantPressure(RAMP_PA)
    array = Array(source)
    array.run(0.03)
    array.node.stick()
    source.pressure = 0.0
    array.run(0.1)
    images = array.images()
    assert len(images) >= 3
    assert all(np.array_equal(codes, np.arange(TAXEL_COUNT)) for _, codes, _ in images)
    assert [c for c, _, _ in images] == list(range(len(images)))  # counter still advances
    array.node.clear_faults()
    array.frames.clear()
    array.run(0.03)
    assert not array.images()[-1][1].any()


def test_dead_taxels_read_zero():
    array = Array()
    array.node.dead_taxels([0, 17, 85])
    array.run(0.03)
    (_, codes, _), = array.images()
    expected = np.arange(TAXEL_COUNT)
    expected[[0, 17, 85]] = 0
    np.testing.assert_array_equal(codes, expected)


def test_dead_taxels_rejects_indices_outside_the_array():
    with pytest.raises(ValueError, match=r"\[86\]"):
        Array().node.dead_taxels([3, 86])
