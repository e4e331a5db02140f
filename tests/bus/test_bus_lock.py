"""The bus lock: one owner per bus, the holder named, released on exit (even a crash)."""

import subprocess
import sys

import pytest

from handbus.bus.bus_lock import BusBusyError, BusLock, bus_key


@pytest.fixture(autouse=True)
def _lock_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("HANDBUS_LOCK_DIR", str(tmp_path))


def test_key_includes_the_udp_port_that_isolates_buses():
    assert bus_key("udp_multicast", "239.74.163.2", {"port": 43113}) == "udp_multicast-239.74.163.2-43113"
    assert bus_key("socketcan", "vcan0", {}) == "socketcan-vcan0"
    assert bus_key("slcan", "/dev/ttyUSB0") == "slcan-_dev_ttyUSB0"


def test_a_second_owner_is_refused_with_the_holder_named():
    with BusLock("socketcan-vcan0", "hand-daemon --rig reference"):
        code = ("import sys; from handbus.bus.bus_lock import BusLock, BusBusyError\n"
                "try:\n  BusLock('socketcan-vcan0', 'handctl jog').acquire()\n"
                "except BusBusyError as e:\n  print(e); sys.exit(3)\n")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert out.returncode == 3
        assert "hand-daemon --rig reference" in out.stdout and "--direct" in out.stdout
    BusLock("socketcan-vcan0", "handctl jog").acquire().release()   # free again


def test_a_holder_that_dies_leaves_no_stale_lock(tmp_path):
    code = ("import os; from handbus.bus.bus_lock import BusLock\n"
            "BusLock('virtual-x', 'doomed').acquire(); os._exit(9)\n")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 9
    lock = BusLock("virtual-x", "next").acquire()
    assert lock.held
    lock.release()


def test_same_process_second_lock_also_refused():
    with BusLock("virtual-y", "first"):
        with pytest.raises(BusBusyError, match="first"):
            BusLock("virtual-y", "second").acquire()
