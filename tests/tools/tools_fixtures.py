"""Shared by the recording / scan / monitor / replay / plot tests: the emulated rig in this
process (stepping in the background), hand-sim as a process on a private udp_multicast port,
and handctl as a process."""

from __future__ import annotations

import asyncio
import contextlib
import os
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
from handbus.bus.config import free_udp_port
from hand_sim_process import start_hand_sim as start_process, stop_process  # noqa: F401 (re-exported)

ROOT = Path(__file__).resolve().parents[2]
REFERENCE_RIG = ROOT / "rigs" / "reference.toml"


def start_hand_sim(rig_path: Path, port: int, *extra: str) -> subprocess.Popen:
    """hand-sim on udp_multicast ``port`` (hand_sim_process.start_hand_sim)."""
    return start_process(rig_path, "--interface", "udp_multicast", "--port", str(port), *extra)


@contextlib.contextmanager
def hand_sim_on_a_free_port(rig_path: Path = None):
    """hand-sim of ``rig_path`` (the reference rig) on a private udp_multicast port; yields the port."""
    port = free_udp_port()
    proc = start_hand_sim(REFERENCE_RIG if rig_path is None else rig_path, port)
    try:
        yield port
    finally:
        stop_process(proc)


def handctl(*argv: str, lock_dir: Path, timeout: float = 120, **kwargs) -> subprocess.CompletedProcess:
    env = {**os.environ, "HANDBUS_LOCK_DIR": str(lock_dir)}
    return subprocess.run([sys.executable, "-m", "handbus.handctl.main", *argv], capture_output=True,
                          text=True, timeout=timeout, env=env, **kwargs)


def with_extra_node(tmp_path: Path, text: str = "") -> Path:
    """The reference rig file plus one F/T board (node 7) that no emulator runs."""
    rig = tmp_path / "rig_with_spare.toml"
    rig.write_text(REFERENCE_RIG.read_text() + text + (
        '\n[[nodes]]\nname = "ft_spare"\nkind = "ft_board"\nnode_id = 7\nserial = 10003\n'))
    return rig


class Stepper:
    """Steps an emulated rig (lock-step SYNCs) in a background task until stopped."""

    def __init__(self, rig):
        self.rig = rig
        self.steps = 0
        self._stop = False
        self._task = None

    async def __aenter__(self) -> "Stepper":
        self._task = asyncio.create_task(self._run())
        return self

    async def _run(self) -> None:
        while not self._stop:
            await self.rig.step(timeout_s=5.0)
            self.steps += 1

    async def until(self, steps: int, timeout_s: float = 120) -> None:
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        while self.steps < steps:
            if self._task.done():
                self._task.result()
            assert loop.time() < end, f"only {self.steps} of {steps} steps in {timeout_s} s"
            await asyncio.sleep(0.01)

    async def __aexit__(self, *exc) -> None:
        self._stop = True
        with contextlib.suppress(asyncio.CancelledError):
            await self._task


def listener_bus(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel)


def rated_load_utilisation(registers, true_calibration: Path):
    """Per channel, the largest share of its ADC room (from the zero-load output to the rail
    the load drives it towards) that any rated load of the gain plan uses at ``registers``,
    computed with the emulator's TRUE calibration. AssertionError if a rated load clips."""
    import numpy as np

    from handbus.ft_calibration import load_calibration
    from handbus.protocol.ft_board import ADC_MAX
    from handbus.calibration.load_plans import RATED, gain_plan

    true = load_calibration(true_calibration)
    gains = np.asarray(registers, dtype=float) / 100.0
    zero = true.wrench_to_volts(np.zeros(6), gains) / true.lsb_volts
    loaded = np.array([true.wrench_to_volts(np.asarray(ld.wrench), gains) / true.lsb_volts
                       for ld in gain_plan(RATED)])
    assert loaded.min() > 0 and loaded.max() < ADC_MAX, loaded     # no rated load clips
    swing = loaded - zero
    return np.where(swing >= 0, swing / (ADC_MAX - zero), -swing / zero).max(axis=0)



def tactile_check_with_a_stuck_taxel(array: str, *, rig_path: Path | None = None, taxel: int = 50, code: int = 40):
    """The library's tactile check (check_tactile) on an emulated rig in this process, with
    ``taxel`` of ``array`` stuck at ``code``; returns its TaxelReport."""
    from handbus.calibration.load_appliers import EmulatedPadPressure
    from handbus.calibration.tactile_procedure import check_tactile
    from handbus.experiments.runner import open_rig

    async def run():
        emu = await (open_rig() if rig_path is None else open_rig(rig_path=rig_path, period_s=None))
        try:
            emu.host.node(array).stuck_taxels([taxel], code)
            presser = EmulatedPadPressure(emu, emu.spec.node(array))
            try:
                async with emu.rig.ticking():
                    return await check_tactile(emu.rig, array, presser, images=3, progress=False)
            finally:
                presser.close()
        finally:
            await emu.close()

    return asyncio.run(run())


def synthetic_taxel_codes(seed: int, *, stuck_taxel: int = 20, stuck_code: int = 33):
    """Five frames of 86 taxel codes at rest (0-1) and under a light and a heavy load (+60,
    +120), with one taxel stuck at ``stuck_code`` in all three: (base, light, heavy)."""
    base = np.random.default_rng(seed).integers(0, 2, (5, 86)).astype(float)
    light, heavy = base + 60, base + 120
    for codes in (base, light, heavy):
        codes[:, stuck_taxel] = stuck_code
    return base, light, heavy
