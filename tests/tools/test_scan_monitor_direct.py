"""handctl scan and monitor on real parts: hand-sim in its own process on a private
udp_multicast port (scan, plain monitor output, the bus lock), and the emulated rig stepping
in this process (monitor rates against the rig's streams)."""

from __future__ import annotations

import json

import pytest

from handbus.bus.bus_lock import BusLock, bus_key
from handbus.protocol.tactile_layout import FRAME_RATE_HZ, SEGMENTS_PER_IMAGE
from handbus.handctl.commands.monitor import monitor_pump
from handbus.experiments.runner import open_rig
from handbus.handctl.tools.direct_bus import open_direct, resolve_bus
from tools_fixtures import REFERENCE_RIG, Stepper, free_udp_port, hand_sim_on_a_free_port, handctl, listener_bus, \
    with_extra_node


@pytest.fixture(scope="module")
def hand_sim():
    with hand_sim_on_a_free_port() as port:
        yield port


def test_scan_finds_the_six_nodes_with_identity_and_names_the_missing_one(hand_sim, tmp_path):
    rig = with_extra_node(tmp_path)
    res = handctl("scan", "--direct", "--rig", str(rig), "--port", str(hand_sim), "--json", lock_dir=tmp_path)
    assert res.returncode == 1, res.stderr            # 1: an expected node is missing
    doc = json.loads(res.stdout)
    nodes = {n["name"]: n for n in doc["nodes"]}
    assert sorted(nodes) == ["ft_left", "ft_right", "gripper", "table", "tactile_left", "tactile_right"]
    assert [n["name"] for n in doc["missing"]] == ["ft_spare"]
    for n in nodes.values():
        assert n["nmt_state"] == "pre-operational" and n["heartbeats"] > 0
    grip, table = nodes["gripper"]["identity"], nodes["table"]["identity"]
    assert grip["vendor_id"] == table["vendor_id"] == 0x0048424E
    assert (grip["product_code"], table["product_code"]) == (0x402, 0x403)
    assert grip["serial"] != table["serial"] and "revision" in grip
    assert nodes["gripper"]["kind"] == "servo_amp" and nodes["table"]["kind"] == "ball_screw_table"
    assert (nodes["ft_left"]["identity"]["serial"], nodes["ft_right"]["identity"]["serial"]) == (10001, 10002)
    assert nodes["tactile_left"]["identity"]["serial"] == 20001
    assert nodes["tactile_left"]["identity"]["pressure_lsb_pa"] == 500      # READ_SCALE: the reference rig's arrays
    assert "pressure_lsb_pa" not in nodes["ft_left"]["identity"]
    assert nodes["ft_left"]["identity"]["streaming"] is False
    assert all(not n["notes"] for n in nodes.values()), [n["notes"] for n in nodes.values()]

    text = handctl("scan", "--direct", "--rig", str(rig), "--port", str(hand_sim), lock_dir=tmp_path)
    assert text.returncode == 1
    assert "missing: ft_spare (ft_board, node 7)" in text.stdout
    assert "tactile_right" in text.stdout and "serial 20002" in text.stdout


def test_scan_without_a_rig_file_finds_the_kinds_by_asking(hand_sim, tmp_path):
    res = handctl("scan", "--direct", "--interface", "udp_multicast", "--channel", "239.74.163.2",
                  "--port", str(hand_sim), "--json", lock_dir=tmp_path)
    assert res.returncode == 0, res.stderr
    nodes = {n["node_id"]: n for n in json.loads(res.stdout)["nodes"]}
    assert sorted(nodes) == [1, 2, 3, 4, 5, 6]
    assert [nodes[i]["kind"] for i in range(1, 7)] == ["servo_amp", "ball_screw_table", "ft_board", "ft_board",
                                                       "tactile_array", "tactile_array"]
    assert all(n["name"] is None and not n["in_rig"] for n in nodes.values())


def test_monitor_prints_plain_lines_when_not_a_tty(hand_sim, tmp_path):
    res = handctl("monitor", "--direct", "--rig", str(REFERENCE_RIG), "--port", str(hand_sim), "--for", "2.5",
                  lock_dir=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "\x1b[" not in res.stdout
    blocks = [b for b in res.stdout.strip().split("\n\n") if b]
    assert len(blocks) >= 2
    last = blocks[-1].splitlines()
    assert "load" in last[0] and "frames/s" in last[0]
    hb = [line for line in last if line.strip().startswith("HEARTBEAT")]
    assert len(hb) == 6 and any("HEARTBEAT tactile_right" in line and "0x706" in line for line in hb)
    assert "State=127" in hb[0]             # decoded: pre-operational
    # no errors, except datagrams a CPU-starved listener lost in the kernel (reported as such)
    assert last[-1] == "errors: none" or last[-1].startswith("errors: udp_kernel_drops ")


def test_direct_tools_refuse_a_bus_a_daemon_owns(tmp_path, monkeypatch):
    monkeypatch.setenv("HANDBUS_LOCK_DIR", str(tmp_path))      # the lock directory handctl uses below
    port = free_udp_port()
    key = bus_key("udp_multicast", "239.74.163.2", {"port": port})
    with BusLock(key, "hand-daemon --rig reference"):
        for argv in (["scan", "--direct"], ["monitor", "--direct", "--for", "1"],
                     ["record", "--direct", "--out", str(tmp_path / "r"), "--for", "1"]):
            res = handctl(*argv, "--rig", str(REFERENCE_RIG), "--port", str(port), lock_dir=tmp_path)
            assert res.returncode == 1, (argv, res.stderr)
            assert "owned by hand-daemon --rig reference" in res.stderr and "--direct" in res.stderr
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("argv, message", [
    (["scan", "--direct", "--rig", "no/such/rig.toml"], "rig file not found"),
    (["monitor", "--direct", "--rig", "{bad}"], "not valid TOML"),
    (["monitor", "--direct", "--rig", str(REFERENCE_RIG), "--for", "-1"], "--for -1"),
    (["scan", "--direct", "--interface", "nonesuch"], "unknown CAN interface 'nonesuch'"),
    (["scan", "--direct", "--rig", str(REFERENCE_RIG), "--port", "99999"], "port must be an integer 1..65535"),
    (["record", "--direct", "--rig", str(REFERENCE_RIG)], "--direct needs --out"),
    (["scan", "--mqtt", "http://x"], "use mqtt://"),
])
def test_bad_input_is_refused_with_exit_2(tmp_path, argv, message):
    for i, a in enumerate(argv):
        if a == "{bad}":
            bad = tmp_path / "bad.toml"
            bad.write_text("[rig\nname = ")
            argv = [*argv[:i], str(bad), *argv[i + 1:]]
    res = handctl(*argv, lock_dir=tmp_path)
    assert res.returncode == 2, res.stderr
    assert message in res.stderr and "Traceback" not in res.stderr


async def test_monitor_rates_match_the_rig_streams(tmp_path, monkeypatch):
    monkeypatch.setenv("HANDBUS_LOCK_DIR", str(tmp_path))
    emu = await open_rig(link="virtual")      # the listener bus hears its virtual channel
    try:
        channel = emu.spec.bus["channel"]
        target = resolve_bus(rig=REFERENCE_RIG, interface="virtual", channel=channel)
        async with open_direct(target, "test monitor", bus=listener_bus(channel)) as direct:
            async with Stepper(emu.rig) as stepper:
                await stepper.until(20)
                lines = []

                class Out:
                    def write(self, text):
                        lines.append(text)

                    def flush(self):
                        pass

                snaps = await monitor_pump(direct.pump, direct.spec, duration_s=4.0, interval_s=2.0, out=Out())
            direct.pump.bus.shutdown()
    finally:
        await emu.close()
    assert len(snaps) == 2
    snap = snaps[-1]
    assert snap["time_base"] == "rig"          # lock-step: per second of rig time
    period = emu.spec.clock.period_s
    rates = snap["frames_per_s"]
    assert rates["SYNC"] == pytest.approx(1 / period, rel=0.02)
    # one F/T sample (frames A and B) and one TPDO1 + TPDO2 per drive on every SYNC
    for name in ("FT_SAMPLE_A ft_left", "FT_SAMPLE_B ft_right", "TPDO1 gripper", "TPDO2 table"):
        assert rates[name] == pytest.approx(1 / period, rel=0.05), name
    # the tactile arrays: 15 segments per image, 38.8 images per second of rig time
    assert rates["TACTILE_SEGMENT tactile_left"] == pytest.approx(SEGMENTS_PER_IMAGE * FRAME_RATE_HZ, rel=0.1)
    # the rig file's budget: ~70 % of 1 Mbit/s at a 2 ms period
    assert 0.5 < snap["load"] < 0.9
    assert snap["errors"] == {}
    text = "".join(lines)
    assert "FT_SAMPLE_A ft_left" in text and "Gauge0=" in text and "Statusword=" in text


def test_monitor_redraws_in_place_on_a_terminal(hand_sim, tmp_path):
    import os
    import pty
    import subprocess
    import sys

    master, slave = pty.openpty()
    env = {**os.environ, "HANDBUS_LOCK_DIR": str(tmp_path), "COLUMNS": "120", "LINES": "40"}
    proc = subprocess.Popen([sys.executable, "-m", "handbus.handctl.main", "monitor", "--direct", "--rig",
                             str(REFERENCE_RIG), "--port", str(hand_sim), "--for", "2.5"],
                            stdout=slave, stderr=subprocess.PIPE, env=env)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:          # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    assert proc.wait(60) == 0, proc.stderr.read().decode()
    screen = b"".join(chunks).decode()
    assert screen.count("\x1b[H\x1b[2J") >= 2          # each refresh clears and redraws
    assert "HEARTBEAT gripper" in screen.split("\x1b[H\x1b[2J")[-1]
