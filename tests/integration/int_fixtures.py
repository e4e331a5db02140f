"""Helpers of the integration tests: the whole stack in one process, and bad input on demand.

- ``running_rig``: the emulated reference rig (firmware_sim NodeHost on its own threads) and
  the host ``handbus.devices.rig.Rig`` on one python-can ``virtual`` channel, brought up in lock-step
  (the pattern of tests/transports/rig_fixtures.py, for the virtual transport only). The
  emulator may be built from a different spec than the host (a node missing, another
  calibration directory), which is how "the rig file and the bus disagree" is tested.
- ``raw_bus`` / ``send_raw``: a plain python-can bus on the same channel, to put frames on the
  wire that no driver would send (wrong DLC, unknown ids, garbage).
- ``reference_data`` / ``dump_toml`` / ``write_rig`` / ``write_calibration``: rig and
  calibration files with one thing wrong, written to a test's tmp_path.
"""

from __future__ import annotations

import asyncio
import contextlib
import copy
import dataclasses
import json
import math
import re
import tomllib
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import can

from handbus.devices.rig import Rig
from handbus.firmware_sim.assembly import build_emulated_rig
from handbus.rig_file import RigSpec, load_rig

ROOT = Path(__file__).resolve().parents[2]
REFERENCE_RIG = ROOT / "rigs" / "reference.toml"
CALIBRATION_DIR = ROOT / "rigs" / "calibration"

#: Safety limit for anything awaited on wall time (never asserted on).
SAFETY_S = 5.0


# -- files ---------------------------------------------------------------------------------
def reference_data() -> dict[str, Any]:
    """The reference rig file as a dict, with the calibration directory made absolute so a
    copy written anywhere still finds the reference calibrations."""
    data = tomllib.loads(REFERENCE_RIG.read_text(encoding="utf-8"))
    data["rig"]["calibration_dir"] = str(CALIBRATION_DIR)
    return data


def reference_calibration(serial: int = 10001) -> dict[str, Any]:
    return tomllib.loads((CALIBRATION_DIR / f"ft_{serial}.toml").read_text(encoding="utf-8"))


def node_entry(data: dict[str, Any], name: str) -> dict[str, Any]:
    """The [[nodes]] table named ``name`` in rig-file data (to edit in place)."""
    for node in data["nodes"]:
        if node["name"] == name:
            return node
    raise KeyError(name)


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(key: str) -> str:
    return key if _BARE_KEY.match(key) else json.dumps(key)


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a valid TOML basic string
    if isinstance(value, Path):
        return json.dumps(str(value))
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in value.items()) + " }"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def dump_toml(data: dict[str, Any]) -> str:
    """TOML text of rig or calibration data: top-level values, [tables], then [[arrays]]
    of tables; anything nested deeper is written inline. Enough for the files of this repo."""
    lines: list[str] = []
    tables, arrays = [], []
    for key, value in data.items():
        if isinstance(value, dict):
            tables.append((key, value))
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            arrays.append((key, value))
        else:
            lines.append(f"{_key(key)} = {_value(value)}")
    for key, table in tables:
        lines += ["", f"[{_key(key)}]"] + [f"{_key(k)} = {_value(v)}" for k, v in table.items()]
    for key, items in arrays:
        for item in items:
            lines += ["", f"[[{_key(key)}]]"] + [f"{_key(k)} = {_value(v)}" for k, v in item.items()]
    return "\n".join(lines) + "\n"


def write_rig(directory: Path, data: dict[str, Any] | str, name: str = "rig.toml") -> Path:
    path = Path(directory) / name
    path.write_text(data if isinstance(data, str) else dump_toml(data), encoding="utf-8")
    return path


def write_calibration(directory: Path, data: dict[str, Any], name: str | None = None) -> Path:
    """Write calibration data as ``ft_<serial>.toml`` (or ``name``) in ``directory``."""
    path = Path(directory) / (name or f"ft_{data['serial']}.toml")
    path.write_text(dump_toml(data), encoding="utf-8")
    return path


def edited(data: dict[str, Any], edit: Callable[[dict[str, Any]], object]) -> dict[str, Any]:
    """A deep copy of ``data`` with ``edit`` applied to it."""
    out = copy.deepcopy(data)
    edit(out)
    return out


# -- specs ---------------------------------------------------------------------------------
def reference_spec() -> RigSpec:
    return load_rig(REFERENCE_RIG)


def without_node(spec: RigSpec, name: str) -> RigSpec:
    """The same rig with one node unplugged (for the emulator side)."""
    spec.node(name)  # must exist
    return dataclasses.replace(spec, nodes=tuple(n for n in spec.nodes if n.name != name))


def on_virtual(spec: RigSpec, channel: str) -> RigSpec:
    return spec.with_bus(interface="virtual", channel=channel, options={})


# -- the running rig -----------------------------------------------------------------------
@dataclass
class RigUnderTest:
    rig: Rig
    host: Any          # handbus.firmware_sim.runner.NodeHost (the emulator)
    channel: str       # the virtual channel both sides are on

    def node(self, name: str):
        """The emulated node ``name`` (reboot(), power(), stick(), saturate(), ...)."""
        return self.host.node(name)

    async def steps(self, n: int) -> None:
        """``n`` lock-step control periods."""
        for _ in range(n):
            await self.rig.step()

    @contextlib.contextmanager
    def raw_bus(self):
        bus = can.Bus(interface="virtual", channel=self.channel)
        try:
            yield bus
        finally:
            bus.shutdown()

    def send_raw(self, frames: Iterable[can.Message]) -> int:
        """Put ``frames`` on the wire as a third node would; returns how many were sent.

        A virtual bus hands each frame to every other bus of the channel inside ``send``, so
        once this returns the emulator and the host pump both have them queued.
        """
        sent = 0
        with self.raw_bus() as bus:
            for msg in frames:
                bus.send(msg)
                sent += 1
        return sent


def frame(arbitration_id: int, data: bytes | Iterable[int] = b"", **kwargs) -> can.Message:
    """A classic CAN frame, 11-bit id unless ``is_extended_id=True`` is passed."""
    kwargs.setdefault("is_extended_id", False)
    data = bytes(data)
    return can.Message(arbitration_id=arbitration_id, data=data, dlc=len(data), **kwargs)


@contextlib.asynccontextmanager
async def running_rig(host_spec: RigSpec | None = None, *, emulator_spec: RigSpec | None = None,
                      bring_up: bool = True, presence_timeout_s: float = SAFETY_S):
    """Yield a RigUnderTest: emulator of ``emulator_spec`` (default: the host's spec) and the
    host Rig of ``host_spec`` (default: the reference rig), both on a fresh virtual channel.

    ``bring_up=False`` stops after ``Rig.open`` (no traffic from the host yet).
    """
    host_spec = host_spec or reference_spec()
    emulator_spec = emulator_spec or host_spec
    channel = f"int-{uuid.uuid4()}"
    host_spec, emulator_spec = on_virtual(host_spec, channel), on_virtual(emulator_spec, channel)
    emulator_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = None
    rig = None
    try:
        emulator = build_emulated_rig(emulator_spec, bus=emulator_bus)
        emulator.start()
        try:
            host_bus = can.Bus(interface="virtual", channel=channel)
            rig = await Rig.open(host_spec, bus=host_bus)
            if bring_up:
                await rig.bring_up(presence_timeout_s=presence_timeout_s)
            yield RigUnderTest(rig, emulator, channel)
        finally:
            if rig is not None:
                await rig.close()
            emulator.stop()
    finally:
        if host_bus is not None:
            host_bus.shutdown()
        emulator_bus.shutdown()


async def wait_until(predicate: Callable[[], bool], what: str, timeout_s: float = SAFETY_S) -> None:
    """Poll ``predicate`` on the event loop (frames keep being dispatched meanwhile); fail
    naming ``what`` if it is still false after the safety limit."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not predicate():
        if loop.time() > deadline:
            raise AssertionError(f"still waiting for: {what} (safety limit {timeout_s:g} s)")
        await asyncio.sleep(0.005)
