"""hand-sim as a process, for the tests that need the emulator on the far side of a socket
(tools, transports, integration): started and waited for until it says ``ready``, stopped
with SIGTERM and then a kill. Importable from every test directory (tests/ is on sys.path:
its conftest.py lives here)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from handbus.daemon.child_stop import terminate_popen


def start_hand_sim(rig_path: Path, *args: str) -> subprocess.Popen:
    """``hand-sim --rig rig_path *args``, once it printed ``ready``; its stderr on failure."""
    proc = subprocess.Popen([sys.executable, "-m", "handbus.firmware_sim.cli", "--rig", str(rig_path), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in proc.stdout:
        if line.strip() == "ready":
            return proc
    proc.wait(10)
    raise RuntimeError(f"hand-sim exited with {proc.returncode}: {proc.stderr.read()[-3000:]}")


def stop_process(proc: subprocess.Popen) -> None:
    """SIGTERM, 10 s for a clean exit, then SIGKILL (nothing if it has exited)."""
    terminate_popen(proc)
