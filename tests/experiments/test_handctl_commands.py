"""handctl finds its commands in handbus/handctl/commands/ and checks input before acting."""

from handbus.handctl import main as handctl


def test_help_lists_the_commands(capsys):
    assert handctl.main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in ("run", "bench"):
        assert f"    {name} " in out


def test_bench_refuses_bad_rates_before_starting_anything(capsys):
    assert handctl.main(["bench", "loop", "--rates", "0"]) == 2
    assert "--rates" in capsys.readouterr().err


def test_bench_refuses_unknown_experiment(capsys):
    assert handctl.main(["bench", "experiments", "--only", "no-such"]) == 2
    assert "unknown experiment 'no-such'" in capsys.readouterr().err
