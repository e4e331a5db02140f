"""Who applies the known loads: the tool itself on the emulated rig, a person on the real one.

Both have ``await apply(load)`` and ``await remove()`` and return once the load is on (the
procedure then lets the sensor settle before it averages). ``close()`` takes every load
off for good.

- ``EmulatedFtLoads``: the emulator's F/T test load (handbus.firmware_sim.world.test_loads) at the
  sensor's site from the rig file (the node's ``sim.site``).
- ``DaemonSimLoads``: the same test load, asked of a running `hand-daemon --sim` (its
  ``sim_load`` command, which reaches the hand-sim child's control socket).
- ``PromptedLoads``: prints what to hang ("hang 5.099 kg pulling along +Fz"), waits for
  Enter; the event loop (and so the rig's SYNC) keeps running while it waits.
- ``EmulatedPadPressure`` / ``PromptedPadPressure``: the same for a tactile pad's even
  test pressure (``await press(pressure_pa, pressure_lsb_pa=...)``: the array's Pa per code,
  so the prompt can say how many codes the person should see).
"""

from __future__ import annotations

import asyncio
import sys

from handbus.protocol.tactile_layout import PRESSURE_LSB_PA

from handbus.calibration.load_plans import KnownLoad


class NoOperator(Exception):
    """Nobody answered a prompt (stdin closed): the real rig needs a person to apply loads."""


async def _ask(prompt: str, stream) -> None:
    print(prompt, end="", file=stream, flush=True)
    line = await asyncio.to_thread(sys.stdin.readline)
    if line == "":
        raise NoOperator("stdin closed while waiting for a load to be applied: on the real rig run the "
                         "calibration from a terminal, with someone at the sensor (or use --sim)")


class EmulatedFtLoads:
    """Known wrenches at the F/T sensor ``node`` of an EmulatedRig, applied by the tool."""

    def __init__(self, emu, node):
        from handbus.firmware_sim.world.test_loads import FtTestLoad

        site = node.sim.get("site", node.name)
        self._load = FtTestLoad(emu.world, site)
        self.description = f"emulated load frame across the sensor at site '{site}'"

    async def apply(self, load: KnownLoad) -> None:
        self._load.apply(load.wrench)

    async def remove(self) -> None:
        self._load.clear()

    def close(self) -> None:
        self._load.close()


class DaemonSimLoads:
    """Known wrenches at the emulated F/T sensor ``name`` behind a running hand-daemon --sim
    (``daemon``: a connected DaemonClient); each call returns once the emulator has stepped
    past the change."""

    def __init__(self, daemon, name: str):
        self._daemon = daemon
        self._name = name
        self.description = "emulated load frame across the sensor, applied by the daemon's emulator (sim_load)"

    async def apply(self, load: KnownLoad) -> None:
        await self._daemon.request("sim_load", {"device": self._name, "wrench": [float(v) for v in load.wrench]},
                                   timeout_s=20.0)

    async def remove(self) -> None:
        await self._daemon.request("sim_load", {"device": self._name, "wrench": None}, timeout_s=20.0)

    def close(self) -> None:
        """Nothing to release here: the caller takes the load off with ``await remove()``
        (the emulator keeps a load until told otherwise), which needs the event loop."""


class PromptedLoads:
    """A person applies each load at the real sensor and presses Enter."""

    description = "loads applied by hand (prompts on the terminal)"

    def __init__(self, stream=None):
        self._stream = stream or sys.stderr
        self._loaded = True   # unknown at start: ask to unload first

    async def apply(self, load: KnownLoad) -> None:
        await _ask(f"\n{load.prompt()}, then press Enter ", self._stream)
        self._loaded = True

    async def remove(self) -> None:
        if self._loaded:
            await _ask("\nremove every load from the sensor, then press Enter ", self._stream)
            self._loaded = False

    def close(self) -> None:
        pass


class EmulatedPadPressure:
    """An even test pressure on the tactile pad ``node`` of an EmulatedRig."""

    def __init__(self, emu, node):
        from handbus.firmware_sim.world.test_loads import PadTestPressure

        self._firmware = emu.host.node(node.name)
        self._original = self._firmware.source
        self._pressure = PadTestPressure(self._original)
        self._firmware.source = self._pressure
        self.description = f"emulated even pressure on pad '{node.sim.get('pad', node.name)}'"

    async def press(self, pressure_pa: float, *, pressure_lsb_pa: float = PRESSURE_LSB_PA) -> None:
        self._pressure.pressure_pa = float(pressure_pa)  # the emulator applies Pa: its scale is its own

    async def release(self) -> None:
        self._pressure.pressure_pa = 0.0

    def close(self) -> None:
        self._firmware.source = self._original


class PromptedPadPressure:
    description = "pad pressed by hand (prompts on the terminal)"

    def __init__(self, stream=None):
        self._stream = stream or sys.stderr

    async def press(self, pressure_pa: float, *, pressure_lsb_pa: float = PRESSURE_LSB_PA) -> None:
        await _ask(f"\npress the whole pad evenly with about {pressure_pa / 1000:.3g} kPa "
                   f"({pressure_pa / pressure_lsb_pa:.0f} codes at {pressure_lsb_pa:g} Pa per code; a flat block "
                   f"and a weight), keep it there and press Enter ", self._stream)

    async def release(self) -> None:
        await _ask("\ntake everything off the pad, then press Enter ", self._stream)

    def close(self) -> None:
        pass
