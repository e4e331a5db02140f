"""can-utils interoperate with the emulated nodes on a real SocketCAN vcan0 (QEMU guest only):
a raw NMT or SDO frame typed with `cansend` gets the answer the protocol defines, as seen
by `candump`."""

from __future__ import annotations

import os
import shutil
import subprocess
import time

import pytest

from rig_fixtures import emulated_reference_rig

pytestmark = pytest.mark.socketcan
CHANNEL = os.environ.get("HANDBUS_VCAN", "vcan0")


@pytest.fixture
def candump():
    if shutil.which("candump") is None or shutil.which("cansend") is None:
        pytest.fail("can-utils (cansend, candump) are not installed: apt-get install can-utils")
    with emulated_reference_rig("socketcan"):
        proc = subprocess.Popen(["candump", "-L", "-t", "z", CHANNEL], stdout=subprocess.PIPE, text=True)
        time.sleep(0.3)

        def frames_after(command: list[str], settle: float = 0.5) -> list[str]:
            subprocess.run(["cansend", CHANNEL, *command], check=True)
            time.sleep(settle)
            return []

        try:
            yield proc, frames_after
        finally:
            proc.terminate()


def _dump(proc) -> list[str]:
    proc.terminate()
    out, _ = proc.communicate(timeout=5)
    # candump -L lines: "(0.123456) vcan0 581#4300100092010200"
    return [line.split()[2] for line in out.splitlines() if len(line.split()) >= 3]


def test_cansend_sdo_read_gets_expedited_answer(candump):
    proc, send = candump
    send(["601#4000100000000000"])  # SDO upload 0x1000:00 from node 1 (the servo amp)
    frames = _dump(proc)
    assert "601#4000100000000000" in frames
    # expedited upload response, 4 bytes: device type 0x00020192 (CiA 402 servo drive)
    assert "581#4300100092010200" in frames


def test_cansend_sdo_unknown_object_gets_abort(candump):
    proc, send = candump
    send(["602#40FF5F0000000000"])  # read 0x5FFF:00 from node 2 (the table): no such object
    frames = _dump(proc)
    assert "582#80FF5F0000000206" in frames  # abort 0x06020000, object does not exist


def test_cansend_nmt_reset_node_reboots_it(candump):
    proc, send = candump
    send(["000#8103"], settle=0.8)  # NMT reset node 3 (an F/T board)
    frames = _dump(proc)
    assert "703#00" in frames  # boot-up heartbeat
    after = frames[frames.index("703#00") + 1:]
    assert "703#7F" in after  # then pre-operational heartbeats
