"""Emulated F/T board: signal chain, quantisation, sample clocks, NMT gating and fault hooks."""

from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from handbus.firmware_sim.ft_board import FtBoardFirmware
from handbus.firmware_sim.sensor_sources import ConstantWrench, FunctionWrench, WorldWrench
from handbus.ft_calibration import load_calibration
from handbus.protocol import definition_path
from handbus.protocol.ft_board import FtCommand, decode_sample_half, encode_command
from handbus.protocol.nmt import NmtCommand, encode_nmt

REPO = Path(__file__).resolve().parents[2]
NODE = 3
A_ID, B_ID = 0x100 + NODE, 0x120 + NODE
MS = 0.001


@pytest.fixture(scope="module")
def calibration():
    return load_calibration(REPO / "rigs/calibration/ft_10001.toml")


class Board:
    """A booted, NMT-operational board with its transmitted frames captured."""

    def __init__(self, calibration, source=None, *, noise_counts=0.0, seed=7, rate_hz=1000.0, mode=0, start=True):
        self.calibration = calibration
        self.frames: list[tuple[int, bytes]] = []
        self.source = ConstantWrench() if source is None else source
        self.node = FtBoardFirmware("ft", NODE, 10001, calibration, self.source,
                                    noise_counts=noise_counts, seed=seed, rate_hz=rate_hz)
        self.node.attach(lambda arbitration_id, data: self.frames.append((arbitration_id, bytes(data))))
        self.node.on_wall_tick(0.0)
        self.nmt(NmtCommand.START)
        if start:
            self.command(FtCommand.START_STREAM, mode)
        self.frames.clear()

    def nmt(self, command):
        self.node.on_frame(can.Message(arbitration_id=0, data=encode_nmt(command, 0), is_extended_id=False), 0.0)

    def command(self, command, argument=0, value=0):
        self.node.on_frame(can.Message(arbitration_id=0x680 + NODE, data=encode_command(command, argument, value),
                                       is_extended_id=False), 0.0)

    def run(self, seconds, dt=MS, start=0.0):
        """Step simulated time from ``start`` (exclusive) by ``dt`` for ``seconds``."""
        for k in range(1, round(seconds / dt) + 1):
            self.node.on_sim_step(start + k * dt)

    def samples(self):
        """(counts (n, 6), sequences (n,), status (n,)) of the captured samples, checking pairing."""
        sample_frames = [(i, d) for i, d in self.frames if i in (A_ID, B_ID)]
        assert [i for i, _ in sample_frames] == [A_ID, B_ID] * (len(sample_frames) // 2)
        halves = [decode_sample_half(d) for _, d in sample_frames]
        a, b = halves[0::2], halves[1::2]
        assert [h.sequence for h in a] == [h.sequence for h in b]
        assert [h.status for h in a] == [h.status for h in b]
        counts = np.array([x.counts + y.counts for x, y in zip(a, b)], dtype=int).reshape(-1, 6)
        return counts, np.array([h.sequence for h in a]), np.array([h.status for h in a])


# -- signal chain and quantisation ----------------------------------------------------------
def test_reference_calibration_resolves_0_0061_newton_per_count(calibration):
    np.testing.assert_allclose(calibration.count_resolution()[0], 25 / 4096)


def test_host_decoding_reproduces_the_true_wrench_within_one_count(calibration):
    rng = np.random.default_rng(3)
    rated = np.array(calibration.rated)
    # rated is the span of the ADC at the power-on gains (25 N = 4096 counts): stay inside it
    wrenches = rng.uniform(-0.4, 0.4, size=(200, 6)) * rated
    script = iter(wrenches)
    board = Board(calibration, FunctionWrench(lambda t: next(script)))
    board.run(0.2)
    counts, _, status = board.samples()
    assert len(counts) == 200 and not np.any(status & 0x3F)
    decoded = calibration.counts_to_wrench(counts)
    error = np.abs(decoded - wrenches)
    assert np.all(error <= calibration.count_resolution())
    # and it is a rounding error, not a bias: it spans both signs around zero
    assert np.all(np.abs((decoded - wrenches).mean(axis=0)) < 0.25 * calibration.count_resolution())


def test_slow_fx_ramp_reads_on_a_lattice_of_25_over_4096_newton(calibration):
    step = 25 / 4096
    board = Board(calibration, FunctionWrench(lambda t: [0.25 * t, 0, 0, 0, 0, 0]))  # 0.25 N/s for 1 s
    board.run(1.0)
    counts, _, _ = board.samples()
    fx = calibration.counts_to_wrench(counts)[:, 0]
    # only gauge 0 moves at this load, so every reading sits on the 1-count lattice
    assert np.all(counts[:, 1:] == counts[0, 1:])
    lattice = (fx - fx[0]) / step
    np.testing.assert_allclose(lattice, np.rint(lattice), atol=1e-9)
    levels = np.unique(np.rint(lattice))
    np.testing.assert_array_equal(levels, np.arange(levels[0], levels[-1] + 1))  # every step visible
    assert len(levels) == pytest.approx(0.25 / step, abs=2)


def test_counts_are_the_documented_chain(calibration):
    wrench = np.array([3.0, -2.0, 10.0, 0.05, -0.04, 0.02])
    board = Board(calibration, ConstantWrench(wrench))
    board.run(0.003)
    counts, _, _ = board.samples()
    expected = np.rint(calibration.wrench_to_volts(wrench) / calibration.lsb_volts)
    np.testing.assert_array_equal(counts, np.tile(expected, (3, 1)))


def test_gain_change_scales_the_load_part_of_the_counts(calibration):
    wrench = np.array([1.5, 0, 0, 0, 0, 0])
    zero = Board(calibration).node.convert(np.zeros(6))[0]
    board = Board(calibration, ConstantWrench(wrench), start=False)
    loaded_at_2 = board.node.convert(wrench)[0]
    board.command(FtCommand.WRITE_GAIN, 0, 600)  # gain 2 -> 6
    board.command(FtCommand.START_STREAM)
    board.run(0.001)
    counts, _, _ = board.samples()
    assert counts[0, 0] - zero[0] == pytest.approx(3 * (loaded_at_2[0] - zero[0]), abs=2)
    np.testing.assert_array_equal(counts[0, 1:], loaded_at_2[1:])  # other channels untouched
    # the host, told the new gain, still reads the true load
    gains = calibration.gains.copy()
    gains[0] = 6.0
    assert calibration.counts_to_wrench(counts[0], gains)[0] == pytest.approx(1.5, abs=25 / 4096 / 3)


@pytest.mark.parametrize("fx, rail", [(40.0, 4095), (-40.0, 0)])
def test_clipping_sets_the_saturation_flag_of_that_gauge(calibration, fx, rail):
    board = Board(calibration, ConstantWrench([fx, 0, 0, 0, 0, 0]))
    board.run(0.002)
    counts, _, status = board.samples()
    assert np.all(counts[:, 0] == rail)
    assert np.all(status & 0x3F == 0b000001)
    assert np.all((counts[:, 1:] > 0) & (counts[:, 1:] < 4095))


@pytest.mark.parametrize("sign", [1, -1])
def test_no_saturation_flags_within_the_rated_span(calibration, sign):
    board = Board(calibration, ConstantWrench(sign * 0.45 * np.array(calibration.rated)), noise_counts=0.3)
    board.run(0.05)
    _, _, status = board.samples()
    assert not np.any(status & 0x3F)


def test_noise_is_reproducible_by_seed(calibration):
    def stream(seed):
        board = Board(calibration, noise_counts=0.3, seed=seed)
        board.run(0.5)
        return board.samples()[0]
    first, again, other = stream(11), stream(11), stream(12)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    spread = first.std(axis=0)
    assert np.all((spread > 0.1) & (spread < 1.0))  # noise of about 0.3 counts + rounding


def test_zero_noise_streams_identical_counts(calibration):
    board = Board(calibration, noise_counts=0.0)
    board.run(0.1)
    counts, _, _ = board.samples()
    assert np.all(counts == counts[0])


# -- sample clocks --------------------------------------------------------------------------
@pytest.mark.parametrize("dt", [0.0005, 0.001, 0.002, 0.0025])
def test_free_running_1000_hz_gives_1000_samples_per_simulated_second(calibration, dt):
    board = Board(calibration)
    board.run(1.0, dt=dt)
    counts, sequence, status = board.samples()
    assert len(counts) == 1000
    np.testing.assert_array_equal(sequence, np.arange(1000) % 256)  # wraps
    assert not np.any(status & 0x40)


def test_accumulated_float_sim_time_does_not_lose_samples(calibration):
    board = Board(calibration)
    t = 0.0
    for _ in range(3000):
        t += 0.001  # how a physics loop builds time: 0.0009999..., 0.0019999...
        board.node.on_sim_step(t)
    assert len(board.samples()[0]) == 3000


def test_set_rate_changes_the_free_running_rate(calibration):
    board = Board(calibration, start=False)
    board.command(FtCommand.SET_RATE, 0, 250)
    board.command(FtCommand.START_STREAM)
    board.frames.clear()
    board.run(2.0)
    assert len(board.samples()[0]) == 500


def test_stream_start_does_not_burst_past_samples(calibration):
    board = Board(calibration, start=False)
    board.run(5.0)  # time passes while stopped
    board.command(FtCommand.START_STREAM)
    board.run(0.010, start=5.0)
    assert len(board.samples()[0]) == 10


def test_sync_mode_sends_one_sample_per_sync_and_none_on_sim_steps(calibration):
    board = Board(calibration, mode=1)
    for k in range(1, 51):
        board.run(0.002, start=(k - 1) * 0.002)
        board.node.on_sync(k, k * 0.002)
    counts, sequence, status = board.samples()
    assert len(counts) == 50
    np.testing.assert_array_equal(sequence, np.arange(50))
    assert np.all(status & 0x40)


def test_sync_mode_samples_the_load_at_the_sync_instant(calibration):
    board = Board(calibration, FunctionWrench(lambda t: [10.0 * t, 0, 0, 0, 0, 0]), mode=1)
    board.node.on_sync(1, 0.5)
    fx = calibration.counts_to_wrench(board.samples()[0])[0, 0]
    assert fx == pytest.approx(5.0, abs=25 / 4096)


def test_free_running_board_ignores_sync(calibration):
    board = Board(calibration, mode=0)
    board.node.on_sync(1, 0.0)
    assert board.frames == []


def test_samples_flow_only_while_operational_and_streaming(calibration):
    board = Board(calibration, start=False)
    board.run(0.01)
    assert board.frames == []  # operational, not streaming
    board.command(FtCommand.START_STREAM)
    board.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    board.frames.clear()
    board.run(0.01, start=0.01)
    board.node.on_sync(1, 0.02)
    assert board.frames == []  # streaming, not operational
    board.nmt(NmtCommand.START)
    board.run(0.01, start=0.02)
    assert len(board.samples()[0]) == 10
    board.command(FtCommand.STOP_STREAM)
    board.frames.clear()
    board.run(0.01, start=0.03)
    assert board.frames == []


def test_powered_off_board_sends_no_samples(calibration):
    board = Board(calibration)
    board.node.power(False)
    board.run(0.01)
    board.node.on_wall_tick(0.5)
    assert board.frames == []


# -- fault hooks ----------------------------------------------------------------------------
def test_stuck_sensor_repeats_its_last_counts(calibration):
    source = ConstantWrench([1.0, 0, 0, 0, 0, 0])
    board = Board(calibration, source, noise_counts=0.3)
    board.run(0.005)
    before, _, _ = board.samples()
    board.node.stick()
    source.wrench = [8.0, 0, 0, 0, 0, 0]
    board.frames.clear()
    board.run(0.005, start=0.005)
    stuck, sequence, _ = board.samples()
    assert np.all(stuck == before[-1])
    np.testing.assert_array_equal(sequence, np.arange(5, 10))  # the board itself is alive
    board.node.clear_faults()
    board.frames.clear()
    board.run(0.001, start=0.010)
    fx = calibration.counts_to_wrench(board.samples()[0])[0, 0]
    assert fx == pytest.approx(8.0, abs=0.02)


@pytest.mark.parametrize("high, rail", [(True, 4095), (False, 0)])
def test_saturate_forces_a_channel_to_its_rail(calibration, high, rail):
    board = Board(calibration)
    board.node.saturate(4, high=high)
    board.run(0.003)
    counts, _, status = board.samples()
    assert np.all(counts[:, 4] == rail)
    assert np.all(status & 0x3F == 1 << 4)
    board.node.clear_faults()
    board.frames.clear()
    board.run(0.001, start=0.003)
    assert board.samples()[2][0] & 0x3F == 0


def test_saturate_rejects_bad_channel(calibration):
    with pytest.raises(ValueError, match="channel 6"):
        Board(calibration).node.saturate(6)


def test_board_fault_sets_status_bit_7(calibration):
    board = Board(calibration, mode=1)
    board.node.set_board_fault(True)
    board.node.on_sync(1, 0.0)
    board.node.set_board_fault(False)
    board.node.on_sync(2, 0.001)
    status = board.samples()[2]
    np.testing.assert_array_equal(status & 0xC0, [0xC0, 0x40])


def test_injected_faults_survive_a_node_reset(calibration):
    board = Board(calibration)
    board.node.saturate(0)
    board.nmt(NmtCommand.RESET_NODE)
    board.nmt(NmtCommand.START)
    board.command(FtCommand.START_STREAM)
    board.frames.clear()
    board.run(0.001)
    assert board.samples()[0][0, 0] == 4095


# -- sources and the DBC cross-check --------------------------------------------------------
class FakeWorld:
    def __init__(self):
        self.time = 0.0
        self.asked = []

    def ft_wrench(self, site):
        self.asked.append(site)
        return np.array([2.0, 0, 0, 0, 0, 0])


def test_world_wrench_reads_the_bound_site(calibration):
    world = FakeWorld()
    board = Board(calibration, WorldWrench(world, "left_ft"))
    board.run(0.002)
    assert world.asked == ["left_ft", "left_ft"]
    assert calibration.counts_to_wrench(board.samples()[0])[0, 0] == pytest.approx(2.0, abs=25 / 4096)


def test_sources_reject_wrong_shapes():
    with pytest.raises(ValueError, match="shape"):
        FunctionWrench(lambda t: [1.0, 2.0])(0.0)
    with pytest.raises(TypeError, match="ft_wrench"):
        WorldWrench(object(), "left_ft")


def test_samples_decode_identically_with_cantools(calibration):
    dbc = cantools.database.load_file(str(definition_path("hand.dbc")))
    board = Board(calibration, ConstantWrench([40.0, 1.0, 2.0, 0.01, 0.02, 0.03]), noise_counts=0.3, mode=1)
    board.node.set_board_fault(True)
    for k in range(1, 4):
        board.node.on_sync(k, k * 0.001)
    counts, sequence, status = board.samples()
    a = [dbc.decode_message(i - NODE, d) for i, d in board.frames if i == A_ID]
    b = [dbc.decode_message(i - NODE, d) for i, d in board.frames if i == B_ID]
    np.testing.assert_array_equal([[m[f"Gauge{g}"] for g in range(3)] for m in a], counts[:, :3])
    np.testing.assert_array_equal([[m[f"Gauge{g}"] for g in range(3, 6)] for m in b], counts[:, 3:])
    assert [m["Sequence"] for m in a + b] == list(sequence) * 2
    for m in a + b:
        assert m["Saturated0"] == 1 and m["SyncMode"] == 1 and m["BoardFault"] == 1
        assert sum(m[f"Saturated{g}"] for g in range(6)) == 1
