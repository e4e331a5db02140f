"""The pump throughput benchmark runs and reports its figures (no timing asserted)."""

from handbus.bench.pump_throughput import measure_pump_throughput


def test_measure_pump_throughput_smoke():
    result = measure_pump_throughput(n_frames=2000, repeats=1)
    for key in (
        "dispatch_frames_per_s",
        "cantools_decode_frames_per_s",
        "pump_virtual_frames_per_s",
        "notifier_cantools_virtual_frames_per_s",
    ):
        assert result[key] > 0
    assert "FT_SAMPLE_A" in result["message"]
