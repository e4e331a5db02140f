"""The full `handctl calibrate ft` through a running hand-daemon (issue 4): `hand-daemon --sim`
as a process behind a real Mosquitto, the tool as another process. The daemon does the
board's part (ft_info, ft_capture, ft_gains, tare), its emulator applies the known loads
(sim_load, through the hand-sim child's control socket), and the file the tool writes is
installed in the daemon's running driver (ft_calibration).

The written calibration is judged against the emulator's TRUE calibration
(rigs/calibration/ft_10001.toml), and the daemon's own F/T telemetry afterwards against the
known test loads. One daemon for the module (a boot costs ~20 s); the calibration runs
first and every later test leaves the installed calibration as it found it.
"""

from __future__ import annotations

import asyncio
import json
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "daemon"))
from daemon_fixtures import Api, broker, cli_request, running_daemon, status_of  # noqa: E402,F401 (broker: a fixture)

from handbus.ft_calibration import dump_calibration, load_calibration  # noqa: E402
from handbus.daemon.api import schema  # noqa: E402
from handbus.calibration.load_plans import RATED  # noqa: E402
from tools_fixtures import rated_load_utilisation  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
TRUE_LEFT = REPO / "rigs" / "calibration" / "ft_10001.toml"
RIG = "ftcal"
FAST = ["--samples", "20", "--settle", "5", "--no-progress"]
#: As tests/tools/test_calibrate_ft.py: the fitted matrix within this fraction of each row's
#: diagonal term of the true one (measured through the daemon: ~3e-4, as in process).
MATRIX_TOLERANCE = 5e-3
#: A known load read back through the daemon's telemetry, per axis, as a fraction of rated:
#: the telemetry is single (decimated, unaveraged) samples, noise 0.3 counts ~ 0.05 % of rated.
READBACK_TOLERANCE = 0.01


@pytest.fixture(scope="module")
def daemon(broker, tmp_path_factory):  # noqa: F811 (the broker fixture)
    with running_daemon(broker, RIG, tmp_path_factory.mktemp("daemon")) as d:
        yield d


def _handctl(broker, *args: str, cwd: Path | None = None, stdin: str = "") -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "handbus.handctl.main", "calibrate", "ft", *args,
                           "--mqtt", broker.url("operator"), "--rig-id", RIG, "--timeout", "20"],
                          input=stdin, capture_output=True, text=True, timeout=600, cwd=cwd)


def _reset_after_starvation(broker, daemon, done) -> bool:
    """True (and the rig reset to ready) if ``done`` failed because the rig faulted on a lost
    heartbeat: on this shared 2-core machine the emulator process is sometimes starved of CPU
    for seconds, a fault of the environment and not of the procedure. Anything else: False."""
    if done.returncode == 0 or "heartbeat lost" not in done.stderr:
        return False
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        cli_request(broker, "operator", RIG, "reset")
        if (status_of(broker, RIG) or {}).get("state") == "ready":
            return True
        time.sleep(0.5)
    raise AssertionError(f"the rig did not come back to ready after a heartbeat fault:\n{daemon.log()}")


@pytest.fixture(scope="module")
def calibrated(broker, daemon, tmp_path_factory):
    out = tmp_path_factory.mktemp("cal") / "ft_10001.toml"
    done = _handctl(broker, "ft_left", "--fit", "--out", str(out), *FAST)
    if _reset_after_starvation(broker, daemon, done):       # once: see there
        done = _handctl(broker, "ft_left", "--fit", "--out", str(out), *FAST)
    return done, out


def _ok(done: subprocess.CompletedProcess, daemon) -> None:
    assert done.returncode == 0, done.stdout + done.stderr + "\n--- daemon log:\n" + daemon.log()


# -- the calibration through the daemon ---------------------------------------------------
def test_calibration_through_the_daemon_writes_a_file_that_loads(calibrated, daemon):
    done, out = calibrated
    _ok(done, daemon)
    assert "calibrating through the daemon of rig 'ftcal' (emulated: the daemon applies the loads)" in done.stdout
    cal = load_calibration(out)
    assert cal.serial == 10001
    assert f"wrote {out}" in done.stdout
    assert "installed in the daemon's driver of ft_left" in done.stdout


def test_gains_tuned_through_the_daemon_put_the_rated_load_at_70_to_95_percent(calibrated, daemon):
    done, out = calibrated
    _ok(done, daemon)
    cal = load_calibration(out)
    assert cal.gain_registers != load_calibration(TRUE_LEFT).gain_registers   # tuned, not kept
    used = rated_load_utilisation(cal.gain_registers, TRUE_LEFT)
    assert np.all(used >= 0.70) and np.all(used <= 0.95), used


def test_matrix_fitted_through_the_daemon_recovers_the_emulators_calibration(calibrated, daemon):
    done, out = calibrated
    _ok(done, daemon)
    cal = load_calibration(out)
    true = load_calibration(TRUE_LEFT)
    scale = np.abs(np.diag(true.matrix))[:, None]
    assert np.all(np.abs(cal.matrix - true.matrix) / scale < MATRIX_TOLERANCE), (cal.matrix - true.matrix) / scale
    assert np.all(np.abs(cal.excitation_offset_volts - true.excitation_offset_volts) < true.lsb_volts)
    assert re.search(r"condition number \d", done.stdout)
    for axis in ("Fx", "Fy", "Fz", "Mx", "My", "Mz"):
        residual = re.search(rf"^{axis}\s+\S+\s+\S+\s+([\d.]+)%$", done.stdout, re.M)
        assert residual and float(residual.group(1)) < 0.1, (axis, done.stdout)


def test_verification_through_the_daemon_passes_on_every_axis(calibrated, daemon):
    done, _ = calibrated
    _ok(done, daemon)
    line = re.search(r"largest error per axis over every load.*?: (.*)$", done.stdout, re.M).group(1)
    worst = dict((a, float(v)) for a, v in re.findall(r"(\w\w) ([\d.]+)%", line))
    assert set(worst) == {"Fx", "Fy", "Fz", "Mx", "My", "Mz"}
    assert all(v < 0.5 for v in worst.values()), worst
    assert "PASS" in done.stdout
    rows = re.findall(r"^(\w\w) [+-][\d.]+ N(?:\*m)?\s+\w\w\s+([-\d.e+]+)\s+([-\d.e+]+)\s+([+-][\d.]+)%",
                      done.stdout, re.M)
    assert len(rows) == 18 and all(abs(float(err)) < 0.5 for *_, err in rows)


# -- the daemon afterwards -----------------------------------------------------------------
async def _telemetry_mean(api: Api, device: str, n: int = 10, timeout_s: float = 30.0) -> np.ndarray:
    """The mean wrench of the next ``n`` valid telemetry messages of ``device``."""
    start = len(api.telemetry(device))
    await api.wait_for(lambda: sum(1 for m in api.telemetry(device)[start:] if m.get("valid")) >= n,
                       timeout_s=timeout_s, what=f"{n} telemetry messages of {device}")
    fresh = [m for m in api.telemetry(device)[start:] if m.get("valid")][:n]
    return np.array([[m[k] for k in ("fx", "fy", "fz", "mx", "my", "mz")] for m in fresh]).mean(axis=0)


async def _settled(api: Api) -> None:
    """Let a few telemetry messages go by after a change (some were sampled before it)."""
    await _telemetry_mean(api, "ft_left", n=3)


async def test_the_daemon_converts_with_the_installed_calibration(calibrated, broker, daemon):
    done, out = calibrated
    _ok(done, daemon)
    fitted = load_calibration(out)
    async with Api(broker, RIG) as api:
        info = await api.ok("ft_info", {"device": "ft_left"})
        assert info["serial"] == 10001 and info["sim"] is True
        assert tuple(info["gain_registers"]) == fitted.gain_registers          # the board has the tuned gains
        assert np.allclose(_matrix_of(info["calibration"]), fitted.matrix, rtol=1e-8, atol=1e-12)
        assert "ft_left" not in (await api.ok("info"))["untared"]               # the tool tared after installing
        # A known wrench on the emulated sensor reads back through the daemon's telemetry.
        await api.subscribe("telemetry/ft_left")
        load = [3.0, -2.0, 20.0, 0.05, -0.04, 0.03]
        applied = await api.ok("sim_load", {"device": "ft_left", "wrench": load})
        assert applied["wrench"] == load
        try:
            await _settled(api)
            measured = await _telemetry_mean(api, "ft_left")
        finally:
            await api.ok("sim_load", {"device": "ft_left", "wrench": None})
        error = np.abs(measured - np.array(load)) / np.array(RATED)
        assert np.all(error < READBACK_TOLERANCE), (measured, error)
        await _settled(api)
        unloaded = await _telemetry_mean(api, "ft_left")
        assert np.all(np.abs(unloaded) / np.array(RATED) < READBACK_TOLERANCE), unloaded


def _matrix_of(text: str) -> np.ndarray:
    from handbus.calibration.calibration_text import calibration_from_toml
    return calibration_from_toml(text).matrix


async def test_a_calibration_installed_with_ft_calibration_is_used_at_once(calibrated, broker, daemon, tmp_path):
    """A deliberately wrong file (every matrix entry doubled) doubles the daemon's forces;
    the fitted one put back reads true again: the command reaches the running conversion."""
    done, out = calibrated
    _ok(done, daemon)
    fitted = load_calibration(out)
    doubled = dump_calibration(type(fitted)(
        serial=fitted.serial, model=fitted.model, adc_bits=fitted.adc_bits,
        adc_full_scale_volts=fitted.adc_full_scale_volts, gain_registers=fitted.gain_registers,
        excitation_offset_volts=fitted.excitation_offset_volts, matrix=2 * fitted.matrix, rated=fitted.rated))
    load = [0.0, 0.0, 10.0, 0.0, 0.0, 0.0]
    async with Api(broker, RIG) as api:
        await api.subscribe("telemetry/ft_left")
        try:
            installed = await api.ok("ft_calibration", {"device": "ft_left", "calibration": doubled})
            assert installed["tared"] is False
            assert "ft_left" in (await api.ok("info"))["untared"]
            await api.ok("tare", {"device": "ft_left"}, timeout_s=40)
            await api.ok("sim_load", {"device": "ft_left", "wrench": load})
            await _settled(api)
            assert abs(await _fz(api) - 20.0) < 0.5
        finally:
            await api.ok("sim_load", {"device": "ft_left", "wrench": None})
            await api.ok("ft_calibration", {"device": "ft_left", "calibration": out.read_text()})
            await api.ok("tare", {"device": "ft_left"}, timeout_s=40)
        await api.ok("sim_load", {"device": "ft_left", "wrench": load})
        try:
            await _settled(api)
            assert abs(await _fz(api) - 10.0) < 0.5
        finally:
            await api.ok("sim_load", {"device": "ft_left", "wrench": None})


async def _fz(api: Api) -> float:
    return float((await _telemetry_mean(api, "ft_left"))[2])


# -- refusals ------------------------------------------------------------------------------
async def test_ft_commands_refuse_bad_params_and_unknown_devices(calibrated, broker, daemon):
    done, out = calibrated
    _ok(done, daemon)
    good_text = out.read_text()
    other_sensor = (REPO / "rigs" / "calibration" / "ft_10002.toml").read_text()
    cases = [
        ("ft_capture", {"device": "ft_left", "samples": 0}, "bad_params", "minimum"),
        ("ft_capture", {"device": "ft_left", "samples": 501}, "bad_params", "maximum"),
        ("ft_capture", {"device": "ft_left", "discard": -1}, "bad_params", "discard"),
        ("ft_capture", {"device": "ft_left", "samples": "many"}, "bad_params", "samples"),
        ("ft_capture", {"device": "ft_left", "images": 5}, "bad_params", "images"),
        ("ft_capture", {"samples": 5}, "bad_params", "device"),
        ("ft_capture", {"device": "ft_middle"}, "unknown_device", "ft_left, ft_right"),
        ("ft_capture", {"device": "tactile_left"}, "unknown_device", "ft_left"),   # no F/T board
        ("ft_gains", {"device": "ft_left", "registers": [100] * 5}, "bad_params", "at least 6"),
        ("ft_gains", {"device": "ft_left", "registers": [100] * 7}, "bad_params", "at most 6"),
        ("ft_gains", {"device": "ft_left", "registers": [100, 100, 0, 100, 100, 100]}, "bad_params", "registers[2]"),
        ("ft_gains", {"device": "ft_left", "registers": [100, 100, 100, 100, 100, 65536]}, "bad_params", "maximum"),
        ("ft_gains", {"device": "ft_left", "registers": [100, 100, 100.5, 100, 100, 100]}, "bad_params", "integer"),
        ("ft_gains", {"device": "ft_left"}, "bad_params", "registers"),
        ("ft_calibration", {"device": "ft_left", "calibration": "serial = 10001\n"}, "bad_params", "missing key"),
        ("ft_calibration", {"device": "ft_left", "calibration": "not toml ["}, "bad_params", "TOML"),
        ("ft_calibration", {"device": "ft_left", "calibration": other_sensor}, "bad_params", "serial 10002"),
        ("ft_calibration", {"device": "ft_right", "calibration": good_text}, "bad_params", "serial 10002"),
        ("sim_load", {"device": "ft_left", "wrench": [1, 2, 3]}, "bad_params", "at least 6"),
        ("sim_load", {"device": "ft_left"}, "bad_params", "wrench"),
        ("sim_load", {"device": "gripper", "wrench": None}, "unknown_device", "ft_left"),
    ]
    async with Api(broker, RIG) as api:
        before = await api.ok("ft_info", {"device": "ft_left"})
        for command, params, code, hint in cases:
            reply = await api.request(command, params)
            schema.validate(reply, schema.REPLY)
            assert reply["ok"] is False and reply["error"]["code"] == code, (command, params, reply)
            assert hint in reply["error"]["message"], (command, params, reply)
        after = await api.ok("ft_info", {"device": "ft_left"})
        assert after["gain_registers"] == before["gain_registers"]           # nothing changed
        assert after["calibration"] == before["calibration"]


async def test_ft_capture_and_gains_refuse_in_estop(calibrated, broker, daemon):
    done, _ = calibrated
    _ok(done, daemon)
    async with Api(broker, RIG) as api:
        registers = (await api.ok("ft_info", {"device": "ft_left"}))["gain_registers"]
        await api.ok("estop", {"reason": "ft calibration test"})
        try:
            for command, params in (("ft_capture", {"device": "ft_left", "samples": 3}),
                                    ("ft_gains", {"device": "ft_left", "registers": registers})):
                reply = await api.request(command, params)
                assert reply["error"]["code"] == "wrong_state" and "reset" in reply["error"]["message"], reply
        finally:
            await api.ok("reset")
        captured = await api.ok("ft_capture", {"device": "ft_left", "samples": 3, "discard": 1})
        assert len(captured["counts"]) == 3 and all(len(c) == 6 for c in captured["counts"])
        assert captured["gain_registers"] == registers


async def test_ft_gains_and_ft_calibration_are_refused_while_a_grasp_reads_the_board(calibrated, broker, daemon):
    done, out = calibrated
    _ok(done, daemon)
    async with Api(broker, RIG) as api:
        await api.subscribe("telemetry/ft_left")
        registers = (await api.ok("ft_info", {"device": "ft_left"}))["gain_registers"]
        await api.ok("select_controller", {"name": "force_servo"})
        await api.ok("set_params", {"close_timeout": 60.0})     # a loaded machine runs the emulator slowly
        try:
            await _grasp(api, broker)
            for command, params in (("ft_gains", {"device": "ft_left", "registers": registers}),
                                    ("ft_calibration", {"device": "ft_left", "calibration": out.read_text()})):
                reply = await api.request(command, params)
                assert reply["ok"] is False and reply["error"]["code"] == "wrong_state", reply
                assert "force_servo" in reply["error"]["message"] and "release" in reply["error"]["message"]
            # reading raw counts moves nothing and is allowed meanwhile
            captured = await api.ok("ft_capture", {"device": "ft_left", "samples": 5})
            assert len(captured["counts"]) == 5
        finally:
            await api.request("release")
            await api.wait_for(lambda: api.telemetry("ft_left") and api.telemetry("ft_left")[-1]["fz"] < 0.2,
                               timeout_s=60, what="fingers open")
            await api.request("disarm")
        assert (await api.ok("ft_info", {"device": "ft_left"}))["gain_registers"] == registers


async def _grasp(api: Api, broker) -> None:
    """arm, enable, grasp 2 N; once more after a reset if a heartbeat fault interrupted it
    (the emulator starved of CPU, see _reset_after_starvation)."""
    for attempt in (1, 2):
        await api.ok("arm")
        await api.ok("enable", {"device": "gripper"}, timeout_s=60)
        reply = await api.request("grasp", {"force": 2.0}, timeout_s=120)
        if reply["ok"]:
            return
        reason = (status_of(broker, RIG) or {}).get("reason", "")
        if attempt == 2 or "heartbeat lost" not in reason:
            raise AssertionError(f"grasp: {reply} (rig: {reason})")
        for _ in range(60):
            if (await api.request("reset"))["ok"]:
                break
            await asyncio.sleep(0.5)


# -- without a daemon: refused before anything is sent --------------------------------------
def _unused_url() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"mqtt://127.0.0.1:{s.getsockname()[1]}"


@pytest.mark.parametrize("args, says", [
    (["--fit", "--load", "Fx=10", "--load", "Fy=-5"], "Add at least 5 more load(s)"),
    (["--fit", "--load", "Fz=80"], "exceeds the rated load"),
    (["--samples", "501"], "at most 500 through a daemon"),
    (["--matrix", str(REPO / "rigs/calibration/ft_10002.toml"), "--rig", str(REPO / "rigs/reference.toml")],
     "serial 10002"),
])
def test_bad_input_through_a_daemon_is_refused_before_connecting(args, says, capsys):
    from handbus.handctl.main import main

    # No broker listens at this URL: a refusal that reached for the daemon would say so instead.
    rc = main(["calibrate", "ft", "ft_left", *args, "--mqtt", _unused_url(), "--timeout", "2"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert says in err


async def test_sim_load_is_refused_by_a_daemon_of_a_real_rig():
    """The command layer of a real Daemon object started without --sim (no rig is brought up
    for this: the refusal comes before any device is looked at)."""
    from handbus.daemon.daemon import Daemon, DaemonOptions

    d = Daemon(DaemonOptions(rig_path=REPO / "rigs" / "reference.toml", sim=False))
    reply = await d.commands.handle("sim_load", json.dumps({"device": "ft_left", "wrench": [0, 0, 5, 0, 0, 0]}).encode())
    schema.validate(reply, schema.REPLY)
    assert reply["ok"] is False and reply["error"]["code"] == "not_sim", reply
    assert "--sim" in reply["error"]["message"] and "person" in reply["error"]["message"]
