"""Benchmarks of hand-daemon on the emulated rig: ``python -m handbus.daemon.bench``.

For each broker (a Mosquitto started here on a free port, and the daemon's embedded
broker) it starts ``hand-daemon --sim`` and measures, from an aiomqtt client:

- command round trip: ``info`` requests one after the other (MQTT v5 response topic +
  correlation data), p50/p99/max over ``--requests`` (300);
- telemetry messages/s received over ``--window`` s at the default rates, and at high
  rates (every node at 500 Hz), with the daemon's own count of dropped telemetry;
- the daemon's resident memory (VmRSS) and CPU (utime+stime over the window, % of one
  core) from /proc/<pid>, while streaming at the default rates;
- the loop's own figures over the window (from its telemetry/loop): rate, late ticks and
  the p99 of its tick lateness.

``--pacing timerfd spin`` runs each broker once per way of clocking the loop (hand-daemon
``--pacing``), so the spin's cost and the kernel timer's are compared in one run.

Rate sets (``--rate-sets``): ``default`` is the daemon as started, ready and idle (its loop
ticks every fifth period: daemon/idle_clock.py); ``full`` the same telemetry with
``--idle-rate 0``, the loop at every period, which is what an armed rig costs; ``high``
every node at 500 Hz (which keeps the loop at every period by itself).

The machine's other load counts in every figure: run it on a quiet machine for numbers
to compare.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import aiomqtt
import numpy as np
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from handbus.controllers.runtime.timer_ticker import PACING_MODES
from handbus.daemon.mqtt_link import NO_DELAY
from handbus.rig_catalog import packaged_rig

REFERENCE_RIG = packaged_rig("reference")
HIGH_RATES = ["servo_amp=500", "ball_screw_table=500", "ft_board=500", "tactile_array=500"]
#: hand-daemon arguments of each rate set (see the module docstring).
RATE_SETS = {"default": [], "full": ["--idle-rate", "0"],
             "high": [a for r in HIGH_RATES for a in ("--telemetry-rate", r)]}
CLK_TCK = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_mosquitto(directory: Path, port: int) -> subprocess.Popen:
    binary = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    conf = directory / "bench-mosquitto.conf"
    lines = [f"listener {port} 127.0.0.1", "allow_anonymous true", "persistence false", "log_type error",
             "set_tcp_nodelay true"]
    if os.geteuid() == 0:
        lines.append("user root")
    conf.write_text("\n".join(lines) + "\n")
    proc = subprocess.Popen([binary, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_port(port)
    return proc


def wait_port(port: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError(f"nothing listens on 127.0.0.1:{port} after {timeout_s:g} s")


def proc_figures(pid: int) -> tuple[float, int]:
    """(CPU seconds used so far, resident kB) of ``pid``."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / CLK_TCK
    rss = next(int(line.split()[1]) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
               if line.startswith("VmRSS:"))
    return cpu, rss


class Client:
    def __init__(self, port: int, rig: str, login: tuple[str, str] | None = None):
        """``login``: (user, password); the embedded broker takes commands only with the local
        operator credential the daemon made (docs/security.md)."""
        self.port, self.rig = port, rig
        self.user, self.password = login or (None, None)
        self.identifier = f"bench-{uuid.uuid4().hex[:6]}"
        self.reply_topic = f"handbus/v1/{rig}/reply/{self.user or 'anonymous'}/{self.identifier}"
        self.pending: dict[bytes, asyncio.Future] = {}
        self.telemetry = 0
        self.loop_messages: list[dict] = []     # telemetry/loop, in order

    async def run(self, body):
        async with aiomqtt.Client("127.0.0.1", self.port, protocol=aiomqtt.ProtocolVersion.V5,
                                  username=self.user, password=self.password, identifier=self.identifier,
                                  socket_options=NO_DELAY) as client:
            await client.subscribe(self.reply_topic, qos=1)
            reader = asyncio.create_task(self._read(client))
            try:
                return await body(client)
            finally:
                reader.cancel()

    async def _read(self, client) -> None:
        async for message in client.messages:
            if str(message.topic) == self.reply_topic:
                fut = self.pending.pop(message.properties.CorrelationData, None)
                if fut is not None:
                    fut.set_result(json.loads(message.payload))
            else:
                self.telemetry += 1
                if str(message.topic).endswith("/telemetry/loop"):
                    self.loop_messages.append(json.loads(message.payload))

    async def request(self, client, command: str, params: dict | None = None) -> dict:
        corr = uuid.uuid4().bytes
        fut = asyncio.get_running_loop().create_future()
        self.pending[corr] = fut
        props = Properties(PacketTypes.PUBLISH)
        props.ResponseTopic, props.CorrelationData = self.reply_topic, corr
        await client.publish(f"handbus/v1/{self.rig}/cmd/{command}", json.dumps(params or {}), qos=1, properties=props)
        return await asyncio.wait_for(fut, 30)


async def wait_ready(port: int, rig: str, daemon: subprocess.Popen, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if daemon.poll() is not None:
            raise RuntimeError(f"hand-daemon exited with {daemon.returncode}")
        try:
            async with aiomqtt.Client("127.0.0.1", port, protocol=aiomqtt.ProtocolVersion.V5) as client:
                await client.subscribe(f"handbus/v1/{rig}/status")
                async with asyncio.timeout(2):
                    async for message in client.messages:
                        if json.loads(message.payload).get("state") == "ready":
                            return
        except (aiomqtt.MqttError, TimeoutError, OSError):
            pass
        await asyncio.sleep(0.5)
    raise RuntimeError("hand-daemon not ready in time")


async def measure(label: str, port: int, daemon: subprocess.Popen, rig: str, args,
                  login: tuple[str, str] | None = None) -> dict:
    await wait_ready(port, rig, daemon)
    client = Client(port, rig, login)

    async def round_trips(mqtt):
        for _ in range(10):                                    # warm-up
            await client.request(mqtt, "info")
        times = []
        for _ in range(args.requests):
            start = time.perf_counter()
            reply = await client.request(mqtt, "info")
            times.append(time.perf_counter() - start)
            assert reply["ok"], reply
        return np.asarray(times) * 1e3

    async def streaming(mqtt):
        await mqtt.subscribe(f"handbus/v1/{rig}/telemetry/#")
        await asyncio.sleep(1.0)
        client.telemetry = 0
        client.loop_messages.clear()
        cpu0, _ = proc_figures(daemon.pid)
        t0 = time.perf_counter()
        await asyncio.sleep(args.window)
        elapsed = time.perf_counter() - t0
        cpu1, rss = proc_figures(daemon.pid)
        info = await client.request(mqtt, "info")
        return client.telemetry / elapsed, 100.0 * (cpu1 - cpu0) / elapsed, rss, info["result"]

    rtt = await client.run(round_trips)
    rate, cpu, rss, info = await client.run(streaming)
    loop = client.loop_messages
    p99s = [m["period_error_p99_s"] for m in loop if m.get("period_error_p99_s") is not None]
    out = {"broker": label, "pacing": args.current_pacing,
           "loop_rate_hz": round(float(np.mean([m["rate_hz"] for m in loop])), 1) if loop else None,
           "late_ticks": loop[-1]["late_ticks"] - loop[0]["late_ticks"] if loop else None,
           "lateness_p99_us": round(1e6 * max(p99s), 1) if p99s else None,
           "rtt_p50_ms": round(float(np.percentile(rtt, 50)), 2),
           "rtt_p99_ms": round(float(np.percentile(rtt, 99)), 2), "rtt_max_ms": round(float(rtt.max()), 2),
           "telemetry_msgs_per_s": round(rate, 1), "daemon_cpu_percent": round(cpu, 1), "daemon_rss_mb": round(rss / 1024, 1),
           "telemetry_dropped": info["mqtt"]["telemetry_dropped"], "expected_msgs_per_s": round(sum(info["telemetry_rates"].values()), 1)}
    return out


def spawn_daemon(rig: str, *extra: str, log: Path, pacing: str = "timerfd",
                 scheduling: "Scheduling | None" = None) -> subprocess.Popen:
    # its local operator credential (embedded broker) goes under the bench's directory
    env = {**os.environ, "HANDBUS_LOCK_DIR": str(log.parent / "locks"), "XDG_STATE_HOME": str(log.parent / "state")}
    preexec = None
    if scheduling is not None:
        env.update(scheduling.env())
        preexec = scheduling.preexec
    return subprocess.Popen([sys.executable, "-m", "handbus.daemon.main", "--rig", str(REFERENCE_RIG), "--sim",
                             "--rig-id", rig, "--pacing", pacing, *extra], stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                            env=env, preexec_fn=preexec)


@dataclass(frozen=True)
class Scheduling:
    """How a bench runs the daemon's process: ``deployed`` as deploy/systemd/hand-daemon.service
    does (Nice=-10 for the daemon and its hand-sim child, the control thread under SCHED_FIFO
    via HANDBUS_RT_PRIORITY), ``isolated`` the same on a machine with a core reserved for the
    timed threads (the last CPU: HANDBUS_RT_CPUS pins the control thread and hand-sim's
    simulation thread there, and everything else this bench starts, the daemon's other threads
    and processes, the broker and the load, is kept on the other CPUs, as ``isolcpus=`` would
    keep it), ``plain`` at the priority of whoever runs the bench."""
    name: str
    nice: int = 0
    rt_priority: int | None = None
    reserve_core: bool = False

    @property
    def reserved_cpu(self) -> int | None:
        return (os.cpu_count() or 1) - 1 if self.reserve_core else None

    def env(self) -> dict[str, str]:
        env = {"HANDBUS_RT_PRIORITY": str(self.rt_priority)} if self.rt_priority else {}
        if self.reserved_cpu is not None:
            env["HANDBUS_RT_CPUS"] = str(self.reserved_cpu)
        return env

    def keep_off_reserved(self) -> None:
        """This process (and so every process it starts) off the reserved core."""
        if self.reserved_cpu is not None:
            os.sched_setaffinity(0, set(range(os.cpu_count() or 1)) - {self.reserved_cpu})

    def preexec(self) -> None:
        if self.nice:
            os.nice(self.nice)

    def permitted(self) -> str | None:
        """None when this process may grant it (root or CAP_SYS_NICE), else why not."""
        if not self.nice and not self.rt_priority:
            return None
        try:
            before = os.getpriority(os.PRIO_PROCESS, 0)
            os.setpriority(os.PRIO_PROCESS, 0, before - 1)
            os.setpriority(os.PRIO_PROCESS, 0, before)
        except PermissionError:
            return "a negative nice and SCHED_FIFO need root or CAP_SYS_NICE"
        if self.reserve_core and (os.cpu_count() or 1) < 2:
            return "reserving a core needs at least two"
        return None


SCHEDULINGS = {"deployed": Scheduling("deployed", nice=-10, rt_priority=20),
               "isolated": Scheduling("isolated", nice=-10, rt_priority=20, reserve_core=True),
               "plain": Scheduling("plain")}


def add_scheduling_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scheduling", choices=sorted(SCHEDULINGS), default="plain",
                        help="deployed: the daemon as deploy/systemd/hand-daemon.service runs it (Nice=-10, the "
                             "control thread SCHED_FIFO 20; needs root or CAP_SYS_NICE, else plain); isolated: "
                             "deployed with the last CPU reserved for the timed threads (HANDBUS_RT_CPUS) and "
                             "everything else this bench starts kept off it; plain: at this shell's priority")


def chosen_scheduling(name: str, prog: str) -> Scheduling:
    """``--scheduling``'s Scheduling, or plain (said on stderr) where it is not permitted.
    ``isolated`` also moves this process, and so every process the bench starts, off the
    reserved core (``keep_off_reserved``)."""
    scheduling = SCHEDULINGS[name]
    refused = scheduling.permitted()
    if refused:
        print(f"{prog}: scheduling {name} is not available here ({refused}); the daemon runs plain",
              file=sys.stderr)
        return SCHEDULINGS["plain"]
    scheduling.keep_off_reserved()
    return scheduling


def operator_login(work: Path) -> tuple[str, str]:
    """The local operator credential a daemon started by ``spawn_daemon(log=work / ...)``
    made for its embedded broker (under work/state)."""
    from handbus.daemon.credentials import load_credential

    credential = load_credential(work / "state" / "handbus" / "operator.json")
    if credential is None:
        raise RuntimeError(f"the daemon made no operator credential under {work / 'state'}")
    return credential.username, credential.password


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def daemon_on_broker(tmp: Path, rig: str, broker: str, *extra: str, scheduling=None):
    """hand-daemon --sim (rig id ``rig``) on a broker of its own for a bench that drives it from outside
    (estop_bench, flood_bench): Mosquitto on a free port (``broker`` "mosquitto"), else the
    daemon's embedded broker there. Yields (port, daemon, mosquitto or None); if the body
    raises, the daemon log's tail goes to stderr first; both processes are stopped on leaving."""
    port = free_port()
    mosquitto = None
    if broker == "mosquitto":
        mosquitto = start_mosquitto(tmp, port)
        where = ["--mqtt", f"mqtt://127.0.0.1:{port}"]
    else:
        where = ["--broker-port", str(port)]
    daemon = spawn_daemon(rig, *extra, *where, log=tmp / "daemon.log", scheduling=scheduling)
    try:
        wait_port(port)
        yield port, daemon, mosquitto
    except Exception:
        print((tmp / "daemon.log").read_text(errors="replace")[-3000:], file=sys.stderr)
        raise
    finally:
        stop(daemon)
        if mosquitto is not None:
            stop(mosquitto)


async def run(args) -> list[dict]:
    results = []
    with tempfile.TemporaryDirectory(prefix="hand-daemon-bench-") as tmp:
        tmp = Path(tmp)
        rate_sets = [r for r in RATE_SETS.items() if r[0] in getattr(args, "rate_sets", tuple(RATE_SETS))]
        for pacing, (label, rates) in itertools.product(args.pacing, rate_sets):
            args.current_pacing = pacing
            extra = list(rates)
            if "mosquitto" in args.brokers:
                port = free_port()
                broker = start_mosquitto(tmp, port)
                daemon = spawn_daemon("bench", "--mqtt", f"mqtt://127.0.0.1:{port}", *extra, log=tmp / "d1.log",
                                      pacing=pacing)
                try:
                    results.append({"rates": label, **await measure("mosquitto", port, daemon, "bench", args)})
                finally:
                    stop(daemon)
                    stop(broker)
            if "embedded" in args.brokers:
                port = free_port()
                daemon = spawn_daemon("bench", "--broker-port", str(port), *extra, log=tmp / "d2.log",
                                      pacing=pacing)
                try:
                    wait_port(port)
                    results.append({"rates": label, **await measure("embedded", port, daemon, "bench", args,
                                                                    operator_login(tmp))})
                finally:
                    stop(daemon)
            print(json.dumps(results[-2:] if len(args.brokers) == 2 else results[-1:], indent=None), flush=True)
    return results


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m handbus.daemon.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--requests", type=int, default=300, help="info round trips per broker")
    p.add_argument("--window", type=float, default=10.0, help="s of telemetry counted")
    p.add_argument("--brokers", nargs="+", default=["mosquitto", "embedded"], choices=["mosquitto", "embedded"])
    p.add_argument("--rate-sets", nargs="+", default=list(RATE_SETS), choices=list(RATE_SETS),
                   help="default: idle as started; full: --idle-rate 0 (what an armed rig costs); high: "
                        "every node at 500 Hz (default: all three)")
    p.add_argument("--pacing", nargs="+", default=["timerfd"], choices=PACING_MODES,
                   help="how the daemon's loop is clocked (hand-daemon --pacing); several: one run each")
    args = p.parse_args(argv)
    results = asyncio.run(run(args))
    print()
    print(f"{'broker':10} {'pacing':8} {'rates':8} {'rtt p50':>9} {'rtt p99':>9} {'telemetry/s':>12} {'expected':>9} "
          f"{'dropped':>8} {'CPU %':>6} {'RSS MB':>7} {'loop Hz':>8} {'late':>5} {'lateness p99':>13}")
    for r in results:
        print(f"{r['broker']:10} {r['pacing']:8} {r['rates']:8} {r['rtt_p50_ms']:7.2f}ms {r['rtt_p99_ms']:7.2f}ms "
              f"{r['telemetry_msgs_per_s']:12.1f} {r['expected_msgs_per_s']:9.1f} {r['telemetry_dropped']:8d} "
              f"{r['daemon_cpu_percent']:6.1f} {r['daemon_rss_mb']:7.1f} {r['loop_rate_hz'] or 0:8.1f} "
              f"{r['late_ticks'] if r['late_ticks'] is not None else '-':>5} "
              f"{r['lateness_p99_us'] if r['lateness_p99_us'] is not None else '-':>10} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
