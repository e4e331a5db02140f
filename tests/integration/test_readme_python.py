"""The README's Python blocks run as written (issue 13: the snippet used a top-level await
and never closed the rig, so it raised, and once fixed by hand warned `UdpMulticastBus was
not properly shut down`).

Each ```python block of the README is run as a script in its own process, in a directory
whose rigs/reference.toml is the packaged one on a private udp_multicast port (a shared
machine: never the file's fixed port), with hand-sim running there as the README says."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from handbus.bus.config import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
RIGS = ROOT / "src" / "handbus" / "rigs"

pytestmark = pytest.mark.slow


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


@pytest.fixture
def rig_dir(tmp_path):
    """tmp/rigs: the packaged rigs, reference.toml on a free port."""
    port = free_udp_port()
    rigs = tmp_path / "rigs"
    shutil.copytree(RIGS, rigs, ignore=shutil.ignore_patterns("__pycache__", "*.py"))
    text = (rigs / "reference.toml").read_text()
    assert "options = { port = 43113 }" in text
    (rigs / "reference.toml").write_text(text.replace("options = { port = 43113 }", f"options = {{ port = {port} }}"))
    sim = subprocess.Popen([sys.executable, "-m", "handbus.firmware_sim.cli", "--rig", str(rigs / "reference.toml")],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in sim.stdout:
            if line.strip() == "ready":
                break
        else:
            raise AssertionError(f"hand-sim did not start: {sim.stderr.read()}")
        yield tmp_path
    finally:
        sim.terminate()
        sim.wait(20)


def test_the_readme_has_a_python_block():
    assert python_blocks(), "the README lost its Python example"


@pytest.mark.parametrize("index", range(len(python_blocks())))
def test_each_python_block_runs_as_written(rig_dir, index, tmp_path):
    script = tmp_path / f"readme_block_{index}.py"
    script.write_text(python_blocks()[index])
    out = subprocess.run([sys.executable, "-W", "error::ResourceWarning", str(script)], cwd=rig_dir,
                         capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    assert "not properly shut down" not in out.stderr and "Traceback" not in out.stderr, out.stderr
    assert out.stdout.strip(), "the block prints what the sensors saw"
