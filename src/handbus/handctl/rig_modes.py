"""The three ways a handctl tool reaches a rig: through the daemon, --direct, or --sim.

- daemon (the default): a running hand-daemon owns the bus; the tool sends it commands over
  MQTT (handbus.handctl.tools.daemon_client).
- ``--direct``: no daemon; the tool opens the rig file's bus itself, taking the bus lock
  (handbus.handctl.tools.direct_bus), so it refuses to run while a daemon owns the bus, and
  brings the rig up through the drivers (handbus.devices.rig.Rig).
- ``--sim``: an emulated rig in this process (handbus.experiments.runner.open_rig), on
  a private virtual channel, lock-step; only here can a tool reach into the emulator (apply
  known loads, inject faults), through ``LocalRig.emu``.

    add_mode_arguments(parser)
    mode = mode_of(args)                         # "daemon", "direct" or "sim"
    async with local_rig(args, "handctl jog") as local:
        local.rig.servo("gripper") ...
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

from handbus.cli_common import BadInput

DAEMON, DIRECT, SIM = "daemon", "direct", "sim"


def add_mode_arguments(parser) -> None:
    """--sim, --direct, --rig with the bus flags, and the daemon's --mqtt/--rig-id/--timeout."""
    from handbus.handctl.tools.daemon_client import add_daemon_arguments
    from handbus.handctl.tools.direct_bus import add_bus_arguments

    parser.add_argument("--sim", action="store_true",
                        help="run on an emulated rig in this process (the --rig file's, default "
                             "rigs/reference.toml), lock-step; the tool applies known loads itself")
    add_bus_arguments(parser)
    add_daemon_arguments(parser)


def mode_of(args) -> str:
    if getattr(args, "sim", False) and getattr(args, "direct", False):
        raise BadInput("--sim and --direct exclude each other: --sim runs an emulated rig in this process, "
                       "--direct opens the rig file's bus")
    if getattr(args, "sim", False):
        return SIM
    if getattr(args, "direct", False):
        return DIRECT
    return DAEMON


@dataclass
class LocalRig:
    """A brought-up host rig in this process; ``emu`` is the EmulatedRig under --sim, else None."""

    rig: object
    spec: object
    emu: object | None = None

    @property
    def emulated(self) -> bool:
        return self.emu is not None


def check_node(spec, name: str, kinds: tuple[str, ...], what: str):
    """The rig file's node ``name`` of one of ``kinds``, or BadInput listing the ones there are."""
    nodes = [n for n in spec.nodes if n.kind in kinds]
    for n in nodes:
        if n.name == name:
            return n
    other = next((n for n in spec.nodes if n.name == name), None)
    # a node of another kind: say what it is and, for the two jog kinds, the command that moves it
    instead = {"ball_screw_table": f"; move it with: handctl jog table {name} --to POS or --by D (m)",
               "servo_amp": f"; jog it with: handctl jog servo {name}"}.get(other.kind, "") if other else ""
    what_it_is = f"'{name}' is a {other.kind}, not a {what}{instead}" if other else f"no {what} named '{name}'"
    raise BadInput(f"rig '{spec.name}': {what_it_is} ({what}s: {', '.join(n.name for n in nodes) or 'none'})")


def rig_spec_for(args):
    """The rig file the tool runs on: --rig, else (for --sim) the reference rig."""
    from handbus.handctl.tools.direct_bus import load_rig_file

    spec = load_rig_file(getattr(args, "rig", None))
    if spec is None and mode_of(args) == SIM:
        from handbus.experiments.runner import REFERENCE_RIG
        spec = load_rig_file(REFERENCE_RIG)
    if spec is None and mode_of(args) == DIRECT:
        raise BadInput("--direct needs --rig RIG.toml: the tool brings the rig's nodes up from it")
    return spec


@contextlib.asynccontextmanager
async def local_rig(args, holder: str):
    """The rig, brought up, for --sim or --direct (see the module doc); closed on exit (drives
    quick-stopped, streams off)."""
    mode = mode_of(args)
    if mode == SIM:
        from handbus.experiments.runner import open_rig

        emu = await open_rig(rig_path=getattr(args, "rig", None))
        try:
            yield LocalRig(emu.rig, emu.spec, emu)
        finally:
            await emu.close()
        return
    if mode != DIRECT:
        raise BadInput("this needs --direct or --sim")
    from handbus.devices.rig import Rig
    from handbus.handctl.tools.direct_bus import open_direct, resolve_bus

    target = resolve_bus(args)
    if target.spec is None:
        raise BadInput("--direct needs --rig RIG.toml: the tool brings the rig's nodes up from it")
    async with open_direct(target, holder) as direct:
        rig = Rig(target.spec, direct.pump, owns_pump=False)
        rig.produces_sync = True                # start_sync below, or step() in lock-step
        try:
            await rig.bring_up()
            if not rig.lock_step:
                rig.start_sync()
            yield LocalRig(rig, target.spec, None)
        finally:
            await rig.close()


def daemon_client(args, spec=None):
    """A DaemonClient for the daemon of --rig-id (else the --rig file's rig, else the one running)."""
    from handbus.handctl.tools.daemon_client import DaemonClient

    rig_id = getattr(args, "rig_id", None) or (spec.name if spec is not None else None)
    return DaemonClient(getattr(args, "mqtt", None), rig=rig_id, timeout_s=getattr(args, "timeout", 5.0))
