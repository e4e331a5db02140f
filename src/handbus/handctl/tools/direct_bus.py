"""Open a rig's bus directly from a handctl tool (``--direct``), owning it for the tool's run.

A tool that opens the bus itself takes the machine-wide bus lock first
(``handbus.bus.bus_lock.BusLock``, the one hand-daemon holds while it owns the bus), so it
refuses to fight a running daemon: ``BusBusyError`` names the holder. The bus comes from the
rig file's ``[bus]`` table with command-line flags over it (``BusConfig.resolve``), or from
the flags alone when no rig file is given.

    from handbus.handctl.tools.direct_bus import add_bus_arguments, resolve_bus, open_direct

    add_bus_arguments(parser)                       # --rig --interface --channel --port --bitrate
    target = resolve_bus(args)                      # BadInput (exit 2) for a bad rig file / flag
    async with open_direct(target, "handctl scan") as direct:
        direct.pump.subscribe_all(...)              # a started FramePump on the bus
        direct.spec                                 # the RigSpec, or None without --rig
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from handbus.errors import ConfigError
from handbus.cli_common import BadInput

if TYPE_CHECKING:       # imported where used: handctl loads every command module at start
    from handbus.bus import BusConfig, FramePump
    from handbus.bus.bus_lock import BusLock
    from handbus.rig_file import RigSpec

__all__ = ["BusTarget", "DirectBus", "add_bus_arguments", "resolve_bus", "open_direct", "BusBusyError"]


def __getattr__(name: str):
    if name == "BusBusyError":      # re-exported without importing the bus layer up front
        from handbus.bus.bus_lock import BusBusyError
        return BusBusyError
    raise AttributeError(name)


@dataclass(frozen=True)
class BusTarget:
    """Which bus a tool means: the resolved python-can config and the rig file, if any."""

    config: "BusConfig"
    spec: "RigSpec | None" = None

    @property
    def lock_key(self) -> str:
        """The bus lock's key: the same one hand-daemon takes for this bus."""
        from handbus.bus.bus_lock import bus_key

        return bus_key(self.config.interface, self.config.channel, self.config.options)

    @property
    def rig_name(self) -> str | None:
        return self.spec.name if self.spec is not None else None


@dataclass
class DirectBus:
    """A bus this process owns for now: the lock held, the pump started."""

    target: BusTarget
    pump: "FramePump"
    lock: "BusLock"

    @property
    def spec(self) -> "RigSpec | None":
        return self.target.spec

    @property
    def config(self) -> "BusConfig":
        return self.target.config


def add_bus_arguments(parser, *, direct_flag: bool = True) -> None:
    """--rig and the bus flags (and --direct unless ``direct_flag`` is False)."""
    parser.add_argument("--rig", type=Path, metavar="NAME|RIG.toml",
                        help="a packaged rig's name (handctl rigs) or a rig file: its [bus] table and its nodes")
    if direct_flag:
        parser.add_argument("--direct", action="store_true",
                            help="open the bus in this process instead of asking a running hand-daemon "
                                 "(refused while a daemon owns the bus)")
    bus = parser.add_argument_group("bus (overrides the rig file's [bus])")
    bus.add_argument("--interface", help="python-can interface: socketcan, udp_multicast, virtual, slcan, ...")
    bus.add_argument("--channel", help="channel: vcan0, a multicast group, a serial port, ...")
    bus.add_argument("--port", type=int, help="udp_multicast port (what isolates buses)")
    bus.add_argument("--bitrate", type=int, help="bit rate in bit/s (for the bus load figure)")


def load_rig_file(path: Path | str | None) -> "RigSpec | None":
    """The rig file at ``path`` (None: no rig file), or BadInput saying what is wrong with it."""
    from handbus.rig_file import load_rig

    if path is None:
        return None
    try:
        return load_rig(path)
    except ConfigError as exc:
        raise BadInput(f"--rig: {exc}") from None


def resolve_bus(args=None, *, rig: Path | str | None = None, interface: str | None = None,
                channel: str | None = None, port: int | None = None, bitrate: int | None = None) -> BusTarget:
    """The bus the flags (from ``args``, or given as keywords) and the rig file name.

    Bad input (no such rig file, invalid TOML, an unknown interface, a bad port) is a
    BadInput whose message says what to fix; nothing is opened here.
    """
    if args is not None:
        rig = getattr(args, "rig", None) if rig is None else rig
        interface = getattr(args, "interface", None) if interface is None else interface
        channel = getattr(args, "channel", None) if channel is None else channel
        port = getattr(args, "port", None) if port is None else port
        bitrate = getattr(args, "bitrate", None) if bitrate is None else bitrate
    from handbus.bus import BusConfig

    spec = load_rig_file(rig)
    options = {"port": port} if port is not None else None
    try:
        config = BusConfig.resolve(spec.bus if spec is not None else None, cli_interface=interface,
                                   cli_channel=channel, cli_bitrate=bitrate, cli_options=options,
                                   source=str(spec.source) if spec is not None else "the command line")
    except ConfigError as exc:
        raise BadInput(str(exc)) from None
    return BusTarget(config, spec)


#: Receive buffer asked for on a udp_multicast socket (the kernel caps it at net.core.rmem_max).
UDP_RECEIVE_BUFFER = 4 * 1024 * 1024


def enlarge_udp_receive_buffer(bus, size: int = UDP_RECEIVE_BUFFER) -> int | None:
    """Give a udp_multicast bus's socket a larger receive buffer; the size granted, or None.

    The default (net.core.rmem_default, 208 KiB here) holds ~200 frame datagrams: 30 ms of
    the reference rig's traffic. A listening tool starved of CPU for longer on a shared
    machine would lose datagrams in the kernel, before any counter of ours sees them. Best
    effort, through python-can's ``_multicast._socket`` (as handbus.bus.udp_datagrams does).
    """
    import socket

    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if not isinstance(sock, socket.socket):
        return None
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
        return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    except OSError:
        return None


def udp_kernel_drops(bus) -> int | None:
    """Datagrams the kernel dropped on a udp_multicast bus's socket (receive buffer full), or
    None where that cannot be read (not udp_multicast, not Linux). Frames lost there never
    reach the pump, so a recorder or monitor reports this figure next to its own counts."""
    import os
    import socket

    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if not isinstance(sock, socket.socket):
        return None
    table = "/proc/net/udp6" if sock.family == socket.AF_INET6 else "/proc/net/udp"
    try:
        inode = str(os.fstat(sock.fileno()).st_ino)
        with open(table) as f:
            for line in f:
                fields = line.split()
                # sl local rem st tx:rx tr:when retrnsmt uid timeout inode ref pointer drops
                if len(fields) >= 13 and fields[9] == inode:
                    return int(fields[12])
    except (OSError, ValueError):
        return None
    return None


@contextlib.asynccontextmanager
async def open_direct(target: BusTarget, holder: str, *, bus=None, drop_own_echoes: bool | None = None):
    """Take the bus lock as ``holder`` (BusBusyError if a daemon or another tool has it), open
    the bus (udp_multicast: with a larger receive buffer, see enlarge_udp_receive_buffer) and
    start a FramePump on it; on exit stop the pump, close the bus, release the lock.

    ``bus`` uses an already open python-can bus instead of opening ``target.config`` (tests on
    a ``virtual`` channel); the lock is taken all the same.
    """
    from handbus.bus import FramePump, open_bus
    from handbus.bus.bus_lock import BusLock

    lock = BusLock(target.lock_key, holder).acquire()
    try:
        owns_bus = bus is None
        if bus is None:
            try:
                bus = open_bus(target.config)
            except ConfigError as exc:
                raise BadInput(str(exc)) from None
        if target.config.interface == "udp_multicast":
            enlarge_udp_receive_buffer(bus)
        pump = FramePump(bus, bitrate=target.config.bitrate, owns_bus=owns_bus,
                         drop_own_echoes=drop_own_echoes)
        pump.start()
        try:
            yield DirectBus(target, pump, lock)
        finally:
            await pump.stop()
    finally:
        lock.release()
