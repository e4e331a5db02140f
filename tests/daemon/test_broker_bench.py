"""The round-trip benchmark measures what it claims: replies matched by correlation data."""

import pytest

from handbus.mqtt_broker import bench


async def test_benchmark_round_trips_through_the_embedded_broker():
    figures = await bench.bench_embedded(round_trips=30, qos=1)
    assert figures["round_trips"] == 30 and figures["qos"] == 1
    assert 0 < figures["p50_ms"] <= figures["p99_ms"] <= figures["max_ms"]


def test_bench_cli_refuses_a_useless_count(capsys):
    with pytest.raises(SystemExit) as exit_:
        bench.main(["--round-trips", "0"])
    assert exit_.value.code == 2
    assert "--round-trips 0: give at least 1" in capsys.readouterr().err
