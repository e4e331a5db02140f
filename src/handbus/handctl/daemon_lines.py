"""hand-daemon's three status lines: starting, ready, stopped (and why).

One line each, on stdout, flushed at once, no colour and no timestamp of our own: in a
terminal they show the daemon is alive and how to reach it; in the journal (systemd adds the
time and the unit) each reads as a sentence. Everything else the daemon says goes through
logging on stderr (-v for more).
"""

from __future__ import annotations

import sys

from handbus.daemon.state_machine import RigState

PREFIX = "hand-daemon:"
DEFAULT_BROKER_PORT = 1883


def say(text: str) -> None:
    print(f"{PREFIX} {text}", file=sys.stdout, flush=True)


def _bus_text(bus: dict) -> str:
    options = bus.get("options") or {}
    port = f" port {options['port']}" if "port" in options else ""
    channel = f" {bus['channel']}" if bus.get("channel") not in (None, "") else ""
    return f"{bus.get('interface', '?')}{channel}{port}"


def starting_line(daemon) -> str:
    spec, opts = daemon.spec, daemon.opts
    bus = "emulated (a hand-sim child on a private udp_multicast port)" if opts.sim else _bus_text(spec.bus)
    broker = "external" if daemon_uses_external_broker(opts) else f"embedded on 127.0.0.1:{opts.broker_port}"
    return (f"starting: rig '{spec.name}' from {spec.source} ({len(spec.nodes)} nodes), bus {bus}, "
            f"broker {broker}; bringing the rig up")


def daemon_uses_external_broker(opts) -> bool:
    import os
    return bool(opts.mqtt_url or os.environ.get("HANDBUS_MQTT_URL"))


def connect_hint(daemon) -> str:
    url = daemon.link.url
    embedded = getattr(daemon, "_broker", None) is not None
    if embedded and url.port == DEFAULT_BROKER_PORT:
        return "handctl daemon status"
    if embedded:
        return f"handctl daemon status --mqtt mqtt://127.0.0.1:{url.port}"
    who = "USER:PASS@" if url.username else ""
    return f"handctl daemon status --mqtt {url.scheme}://{who}{url.host}:{url.port} (or set HANDBUS_MQTT_URL)"


def ready_line(daemon) -> str:
    rig = daemon.rig
    sim = daemon.sim_child
    bus = _bus_text(rig.spec.bus) + (f" (hand-sim pid {sim.proc.pid})" if sim is not None and sim.proc else "")
    text = (f"ready: rig '{daemon.spec.name}' as '{daemon.rig_id}', {len(rig.drivers)} nodes up, "
            f"{rig.spec.clock.mode} {rig.period_s * 1000:g} ms, bus {bus}, broker {daemon.link.url.redacted()}; "
            f"connect: {connect_hint(daemon)}")
    if daemon.untared:
        text += "; not zeroed: " + ", ".join(f"{n} (handctl daemon tare device={n})" for n in daemon.untared)
    return text


def stopped_line(daemon, code: int) -> str:
    why = daemon.stop_reason or "stop requested"
    return f"stopped ({why}): axes stopped, drives disabled, offline published; exit {code}"


def announce_ready_once(daemon) -> None:
    """Print the ready line the first time the rig comes up (not after each reset)."""
    done = []

    def on_state(old: RigState, new: RigState, reason: str) -> None:
        if new == RigState.READY and old == RigState.OFFLINE and not done:
            done.append(True)
            say(ready_line(daemon))

    daemon.state.add_listener(on_state)
