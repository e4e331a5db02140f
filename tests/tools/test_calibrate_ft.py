"""`handctl calibrate ft` on the emulated rig (--sim), where the tool applies the known loads
itself, and its refusals. The written calibration is judged against the emulator's TRUE
calibration (rigs/calibration/ft_10001.toml, what the emulated board converts with), not
against the tool's own report."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from handbus.ft_calibration import load_calibration
from handbus.handctl.main import main
from tools_fixtures import rated_load_utilisation

REPO = Path(__file__).resolve().parents[2]
TRUE_LEFT = REPO / "rigs" / "calibration" / "ft_10001.toml"
FAST = ["--samples", "20", "--settle", "5", "--no-progress"]

#: The fitted matrix must match the true one within this fraction of each row's diagonal
#: term (measured: 3e-4 with 20 samples per load, noise 0.3 counts).
MATRIX_TOLERANCE = 5e-3


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    out = tmp_path_factory.mktemp("cal") / "ft_10001.toml"
    import contextlib
    import io
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        rc = main(["calibrate", "ft", "ft_left", "--sim", "--fit", "--out", str(out), *FAST])
    return rc, stdout.getvalue(), stderr.getvalue(), out


def test_calibration_runs_and_writes_a_loadable_file(fitted):
    rc, stdout, stderr, out = fitted
    assert rc == 0, stdout + stderr
    cal = load_calibration(out)             # the documented format's own checks pass
    assert cal.serial == 10001
    assert f"wrote {out}" in stdout


def test_gains_put_the_rated_load_at_70_to_95_percent_without_clipping(fitted):
    rc, _, _, out = fitted
    assert rc == 0
    used = rated_load_utilisation(load_calibration(out).gain_registers, TRUE_LEFT)
    assert np.all(used >= 0.70) and np.all(used <= 0.95), used


def test_fitted_matrix_recovers_the_emulators_calibration(fitted):
    rc, stdout, _, out = fitted
    assert rc == 0
    cal = load_calibration(out)
    true = load_calibration(TRUE_LEFT)
    scale = np.abs(np.diag(true.matrix))[:, None]
    assert np.all(np.abs(cal.matrix - true.matrix) / scale < MATRIX_TOLERANCE), (cal.matrix - true.matrix) / scale
    # the zero-load outputs are the sensor's (within a count)
    assert np.all(np.abs(cal.excitation_offset_volts - true.excitation_offset_volts) < true.lsb_volts)
    # residuals and condition number are reported per axis
    assert re.search(r"condition number \d", stdout)
    for axis in ("Fx", "Fy", "Fz", "Mx", "My", "Mz"):
        assert re.search(rf"^{axis}\s+\S+\s+\S+\s+[\d.]+%$", stdout, re.M), axis


def test_verification_errors_are_small_on_every_axis(fitted):
    rc, stdout, _, _ = fitted
    assert rc == 0
    line = re.search(r"largest error per axis over every load.*?: (.*)$", stdout, re.M).group(1)
    worst = dict((a, float(v)) for a, v in re.findall(r"(\w\w) ([\d.]+)%", line))
    assert set(worst) == {"Fx", "Fy", "Fz", "Mx", "My", "Mz"}
    assert all(v < 0.5 for v in worst.values()), worst
    assert "PASS" in stdout
    # applied vs measured table rows, each axis loaded at +-50 % and +100 % of rated
    rows = re.findall(r"^(\w\w) [+-][\d.]+ N(?:\*m)?\s+\w\w\s+([-\d.e+]+)\s+([-\d.e+]+)\s+([+-][\d.]+)%", stdout, re.M)
    assert len(rows) == 18
    for _, applied, measured, err in rows:
        assert abs(float(err)) < 0.5


def test_vendor_matrix_keeps_its_matrix_and_verifies(tmp_path, capsys):
    out = tmp_path / "ft.toml"
    rc = main(["calibrate", "ft", "ft_left", "--sim", "--matrix", str(TRUE_LEFT), "--keep-gains",
               "--rated-load", "10", "10", "20", "0.1", "0.1", "0.1", "--out", str(out), *FAST])
    stdout = capsys.readouterr().out
    assert rc == 0, stdout
    assert np.array_equal(load_calibration(out).matrix, load_calibration(TRUE_LEFT).matrix)
    assert "PASS" in stdout and f"matrix: from {TRUE_LEFT}" in stdout


def test_vendor_matrix_of_another_sensor_is_refused(capsys):
    rc = main(["calibrate", "ft", "ft_left", "--sim", "--matrix", str(REPO / "rigs/calibration/ft_10002.toml")])
    assert rc == 2
    assert "serial 10002" in capsys.readouterr().err


def test_too_few_loads_is_refused_before_anything_runs(capsys):
    rc = main(["calibrate", "ft", "ft_left", "--sim", "--fit", "--load", "Fx=10", "--load", "Fy=-5"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "Fz, Mx, My, Mz are never loaded" in err
    assert "Add at least 5 more load(s)" in err


def test_six_independent_loads_leave_no_residual_and_are_refused(capsys):
    loads = ["Fx=10", "Fy=10", "Fz=20", "Mx=0.1", "My=0.1", "Mz=0.1"]
    rc = main(["calibrate", "ft", "ft_left", "--sim", "--fit", *sum((["--load", x] for x in loads), [])])
    assert rc == 2
    assert "add at least 1 more load" in capsys.readouterr().err


def test_degenerate_loads_say_which_axes_are_tied(capsys):
    # a weight always hung on the same lever: Fx and My in one fixed ratio
    loads = ["Fx=10,My=0.1", "Fx=-10,My=-0.1", "Fx=5,My=0.05", "Fy=10", "Fz=20", "Mx=0.1", "Mz=0.1", "Fy=-10"]
    rc = main(["calibrate", "ft", "ft_left", "--sim", "--fit", *sum((["--load", x] for x in loads), [])])
    err = capsys.readouterr().err
    assert rc == 2
    assert re.search(r"(Fx and My|My and Fx) are only ever loaded together", err), err
    assert "Add at least 1 more load(s)" in err


def test_load_beyond_rated_and_bad_syntax_are_refused(capsys):
    assert main(["calibrate", "ft", "ft_left", "--sim", "--fit", "--load", "Fz=80"]) == 2
    assert "exceeds the rated load" in capsys.readouterr().err
    assert main(["calibrate", "ft", "ft_left", "--sim", "--fit", "--load", "Fq=1"]) == 2
    assert "AXIS=VALUE" in capsys.readouterr().err


def test_full_calibration_through_a_daemon_goes_for_the_daemon(capsys):
    """No longer refused as tare-only (tests/tools/test_calibrate_ft_daemon.py runs it through
    a real daemon): with no broker at the URL, the tool says it cannot reach one."""
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        url = f"mqtt://127.0.0.1:{s.getsockname()[1]}"
    rc = main(["calibrate", "ft", "ft_left", "--fit", "--mqtt", url, "--timeout", "2"])
    err = capsys.readouterr().err
    assert rc != 0 and rc != 2, err
    assert "cannot reach the MQTT broker" in err and "only tare" not in err


def test_unknown_sensor_names_the_ones_there_are(capsys):
    assert main(["calibrate", "ft", "ft_middle", "--sim"]) == 2
    assert "ft_left, ft_right" in capsys.readouterr().err
