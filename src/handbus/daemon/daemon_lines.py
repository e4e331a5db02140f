"""hand-daemon's three status lines: starting, ready, stopped (and why).

One line each, on stdout, flushed at once, no colour and no timestamp of our own: in a
terminal they show the daemon is alive and how to reach it (without them "terminal 1" of the
README looked hung); in the journal, where systemd adds the time and ``hand-daemon[pid]:``,
each reads as a sentence, so the ``hand-daemon:`` prefix is left out there ($JOURNAL_STREAM
is set when stdout is the journal). Everything else the daemon says goes through logging on
stderr (-v for more).

    hand-daemon: starting: rig 'reference' from rigs/reference.toml (6 nodes), bus emulated ..., broker embedded ...
    hand-daemon: ready: rig 'reference' as 'reference', 6 nodes up, ...; connect: handctl daemon status
    hand-daemon: stopped (SIGINT): axes stopped, drives disabled, offline published; exit 0
"""

from __future__ import annotations

import os
import sys

from handbus.daemon.broker_choice import DEFAULT_BROKER_PORT, ENV_URL
from handbus.daemon.state_machine import RigState

PREFIX = "hand-daemon:"


def say(text: str) -> None:
    prefix = "" if os.environ.get("JOURNAL_STREAM") else f"{PREFIX} "
    print(f"{prefix}{text}", file=sys.stdout, flush=True)


def bus_text(bus: dict) -> str:
    """``udp_multicast 239.74.163.2 port 43113``: what a bus monitor needs to attach."""
    options = bus.get("options") or {}
    port = f" port {options['port']}" if "port" in options else ""
    channel = f" {bus['channel']}" if bus.get("channel") not in (None, "") else ""
    return f"{bus.get('interface', '?')}{channel}{port}"


def uses_external_broker(opts) -> bool:
    return bool(opts.mqtt_url or os.environ.get(ENV_URL))


def starting_line(daemon) -> str:
    spec, opts = daemon.spec, daemon.opts
    if opts.sim:
        where = f"port {opts.sim_port}" if opts.sim_port else "a private udp_multicast port"
        bus = f"emulated (a hand-sim child on {where})"
    else:
        bus = bus_text(spec.bus)
    port = opts.broker_port if opts.broker_port else "a free port"
    broker = "external" if uses_external_broker(opts) else f"embedded on 127.0.0.1:{port}"
    return (f"starting: rig '{spec.name}' from {spec.source} ({len(spec.nodes)} nodes), bus {bus}, "
            f"broker {broker}; bringing the rig up")


def connect_hint(daemon) -> str:
    """The command that reaches this daemon from another terminal, as typed."""
    url = daemon.link.url
    if not uses_external_broker(daemon.opts):
        if url.port == DEFAULT_BROKER_PORT:
            return "handctl daemon status"
        return f"handctl daemon status --mqtt mqtt://127.0.0.1:{url.port}"
    who = "USER:PASS@" if url.username else ""
    return f"handctl daemon status --mqtt {url.scheme}://{who}{url.host}:{url.port} (or set HANDBUS_MQTT_URL)"


def ready_line(daemon) -> str:
    rig = daemon.rig
    sim = daemon.sim_child
    bus = bus_text(rig.spec.bus) + (f" (hand-sim pid {sim.proc.pid})" if sim is not None and sim.proc else "")
    text = (f"ready: rig '{daemon.spec.name}' as '{daemon.rig_id}', {len(rig.drivers)} nodes up, "
            f"clock {rig.spec.clock.mode} {rig.period_s * 1000:g} ms, bus {bus}, "
            f"broker {daemon.link.url.redacted()}; connect: {connect_hint(daemon)}")
    if daemon.untared:
        text += "; not zeroed: " + ", ".join(f"{n} (handctl daemon tare device={n})" for n in daemon.untared)
    return text


class StatusLines:
    """Prints the starting line now, the ready line the first time the rig comes up (not
    after each reset), and the stopped line with the reason the daemon gives."""

    def __init__(self, daemon):
        self.daemon = daemon
        self.was_ready = False
        say(starting_line(daemon))
        daemon.state.add_listener(self._on_state)

    def _on_state(self, old: RigState, new: RigState, reason: str) -> None:
        if new == RigState.READY and old == RigState.OFFLINE and not self.was_ready:
            self.was_ready = True
            say(ready_line(self.daemon))

    def stopped(self, code: int, error: BaseException | None = None) -> None:
        if error is not None:
            # the error itself is on stderr already; the journal line says where it stopped
            stage = "while running" if self.was_ready else "before the rig was up"
            say(f"stopped ({stage}: {error}); exit {code}")
            return
        why = self.daemon.stop_reason or "stop requested"
        if not self.was_ready:
            say(f"stopped ({why} during bring-up): nothing was enabled; exit {code}")
            return
        say(f"stopped ({why}): axes stopped, drives disabled, offline published; exit {code}")
