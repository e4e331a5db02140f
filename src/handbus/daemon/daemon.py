"""hand-daemon's wiring: from the rig file to a served API, and back to a safe stop.

Start: (embedded broker if no --mqtt) -> MQTT link (status offline until the rig is up) ->
(--sim: hand-sim child on a private udp_multicast port, free-running) -> bus lock -> Rig
open + bring_up -> F/T tare and tactile baseline (fingers open, nothing touching) -> the
control loop (always running: it sends SYNC and runs whatever controllers are active) ->
telemetry on the loop's tick, events, supervisor -> state ready, READY=1.

Stop (SIGTERM/SIGINT, or the loop of the event loop ending): STOPPING=1, every controller
stopped with a quick stop of its axes, every drive quick-stopped then disabled while the
loop still sends SYNC, recording flushed and closed, offline published, rig closed,
child and broker stopped, exit 0.

The control loop never waits for MQTT: the link only queues (bounded), and a broker that
goes away changes nothing here. The jog is a dead-man inside the loop (controllers.py).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

from handbus.controllers.runtime import ControlLoop, PacedTicker, declaration_of
from handbus.devices.cia402.ball_screw_table import BallScrewTable
from handbus.devices.cia402.servo_amp import ServoAmp
from handbus.devices.ft_board import FtBoard
from handbus.devices.network.errors import DeviceTimeout
from handbus.devices.rig import Rig
from handbus.devices.tactile import TactileArray
from handbus.bus import BusConfig
from handbus.bus.bus_lock import BusLock, bus_key
from handbus.errors import HandbusError
from handbus.protocol.cia402 import Mode
from handbus.rig_file import load_rig
from handbus.daemon.api import topics
from handbus.rig_budget import rig_bus_budget
from handbus.daemon import controllers as ctl
from handbus.daemon import systemd
from handbus.daemon.commands import CommandError, CommandHandlers, error
from handbus.daemon.events import EventSource
from handbus.daemon.mqtt_link import BrokerUrl, MqttLink, Request, TlsOptions, parse_broker_url
from handbus.daemon.sim_child import SimChild, relaxed_timers
from handbus.daemon.state_machine import RigState, StateMachine
from handbus.daemon.telemetry import TelemetrySampler, parse_rates

log = logging.getLogger(__name__)

TARE_SAMPLES = 100
BASELINE_IMAGES = 5


@dataclass
class DaemonOptions:
    rig_path: Path
    mqtt_url: str | None = None
    sim: bool = False
    rig_id: str | None = None
    record_dir: Path | None = None
    telemetry_rates: list[str] = field(default_factory=list)
    broker_port: int = 1883
    broker_password_file: Path | None = None
    broker_acl_file: Path | None = None
    tls: TlsOptions | None = None
    presence_timeout_s: float = 15.0
    tare_at_start: bool = True
    spin_s: float = 0.0005
    max_backoff_s: float = 5.0
    sim_port: int | None = None        # --sim: the hand-sim child's udp_multicast port (None: a free one)


class DaemonTicker:
    """The loop's tick: paced to wall time at the rig period; free-running sends SYNC at
    each deadline, lock-step steps the rig after it. Then telemetry samples (on_period)."""

    def __init__(self, rig: Rig, spin_s: float):
        self.rig = rig
        self.period_s = rig.period_s
        on_deadline = None if rig.lock_step else rig.send_sync
        self._paced = PacedTicker(rig.period_s, spin_s=spin_s, on_deadline=on_deadline)
        self.stats = self._paced.stats
        self.on_period = None

    async def tick(self) -> int:
        periods = await self._paced.tick()
        if self.rig.lock_step:
            try:
                await self.rig.step()
            except DeviceTimeout as exc:
                log.warning("%s", exc)
        if self.on_period is not None:
            try:
                self.on_period(periods)
            except Exception:
                log.exception("telemetry sampling failed")
        return periods


class Daemon:
    def __init__(self, options: DaemonOptions):
        self.opts = options
        self.spec = load_rig(options.rig_path)
        self.rig_id = topics.check_rig_id(options.rig_id or self.spec.name)
        self.state = StateMachine()
        self.params = {name: p.default for name, p in ctl.PARAMS.items()}
        self.selected = "force_servo"
        self.commands = CommandHandlers(self)
        self.rig: Rig | None = None
        self.loop: ControlLoop | None = None
        self.ticker: DaemonTicker | None = None
        self.sampler: TelemetrySampler | None = None
        self.events: EventSource | None = None
        self.link: MqttLink | None = None
        self.recorder = None
        self.recording_dir: Path | None = None
        self._broker = None
        self._recorder_class = None
        self._recorder_error: str | None = "not loaded"
        self._sim: SimChild | None = None
        self._lock: BusLock | None = None
        self._stop = asyncio.Event()
        self._tasks: list[asyncio.Task] = []
        self._request_tasks: set[asyncio.Task] = set()
        self._pending_faults: list[tuple[str, str]] = []
        self._jogs: dict[str, ctl.JogVelocity] = {}
        self.untared: list[str] = []
        self._controllers: dict[str, object] = {}     # what runs in the loop, by name
        self._homed: set[str] = set()
        # How long a sensor stream may pause before a tare gives up: the emulator on a busy
        # machine pauses far longer than hardware does.
        self.sensor_idle_timeout_s = 10.0 if options.sim else 1.0
        self._activities: dict[str, int] = {}
        self.started = time.time()
        self.exit_code = 0
        self.stop_reason: str | None = None     # why run() returned (a signal's name, ...)

    # -- status -----------------------------------------------------------------------------
    def status(self) -> dict:
        active = list(self.loop.active) if self.loop is not None else []
        grasp = next((a for a in active if a in ctl.CONTROLLERS), None)
        return {"api": topics.API_VERSION, "rig": self.rig_id, "state": self.state.state.value,
                "reason": self.state.reason, "pid": os.getpid(), "time": round(time.time(), 3),
                "controller": grasp, "selected_controller": self.selected, "active": active,
                "recording": self.recorder is not None}

    def status_changed(self) -> None:
        if self.link is not None:
            self.link.status_changed()

    @property
    def sim_child(self) -> SimChild | None:
        """The hand-sim child under --sim (its control socket loads the emulated sensors), else None."""
        return self._sim

    def info(self) -> dict:
        nodes = []
        for node in self.spec.nodes:
            drv = self.rig.drivers[node.name]
            hb = self.rig.presence.get(node.name)
            identity = {}
            if getattr(drv, "identity", None) is not None:
                i = drv.identity
                identity = {"vendor_id": i.vendor_id, "product_code": i.product_code, "revision": i.revision,
                            "serial": i.serial}
            elif getattr(drv, "serial", None) is not None:
                identity = {"serial": drv.serial}
            nodes.append({"name": node.name, "kind": node.kind, "node_id": node.node_id,
                          "nmt_state": hb.state.name if hb is not None and hb.state is not None else None,
                          "identity": identity, "fault": getattr(drv, "fault", None)})
        return {"api": topics.API_VERSION, "rig": self.rig_id, "rig_name": self.spec.name,
                "state": self.state.state.value, "reason": self.state.reason, "nodes": nodes,
                "controllers": [{"name": n, "description": d} for n, d in ctl.CONTROLLERS.items()],
                "selected_controller": self.selected, "active": list(self.loop.active),
                "params": dict(self.params), "param_specs": [p.describe() for p in ctl.PARAMS.values()],
                "period_s": self.rig.period_s, "clock": self.rig.spec.clock.mode, "sim": self.opts.sim,
                "telemetry_rates": self.sampler.effective_rates(), "mqtt": dict(self.link.stats),
                "recording": self.recording_dir is not None and self.recorder is not None,
                "untared": list(self.untared),
                "pid": os.getpid(), "uptime_s": round(time.time() - self.started, 1)}

    # -- requests --------------------------------------------------------------------------
    def on_request(self, request: Request) -> None:
        task = asyncio.create_task(self._serve_request(request))
        self._request_tasks.add(task)
        task.add_done_callback(self._request_tasks.discard)

    async def _serve_request(self, request: Request) -> None:
        if self.rig is None or self.loop is None:
            if request.name == "estop":
                self.state.estop("estop during start-up")
            reply = error("wrong_state", f"{request.name}: the rig is still coming up (state "
                          f"{self.state.state.value}); retry when status says ready")
        else:
            reply = await self.commands.handle(request.name, request.payload)
        log.debug("%s -> %s", request.name, reply)
        self.link.reply(request, reply)

    # -- motion ----------------------------------------------------------------------------
    @contextlib.contextmanager
    def activity(self, what: str):
        """Something moving outside the loop's controllers (a table move): running."""
        self._activities[what] = self._activities.get(what, 0) + 1
        self._update_activity()
        try:
            yield
        finally:
            self._activities[what] -= 1
            if not self._activities[what]:
                del self._activities[what]
            self._update_activity()

    def _update_activity(self) -> None:
        busy = bool(self.loop.active) or bool(self._activities)
        before = self.state.state
        self.state.activity(busy, ", ".join(list(self.loop.active) + list(self._activities)) or "idle")
        if self.state.state != before:
            self.status_changed()

    def start_jog(self, axis: str, velocity: float, hold_s: float) -> bool:
        jog = self._jogs.get(axis)
        if jog is not None and jog.name in self.loop.active:
            jog.renew(velocity, hold_s)
            return True
        jog = ctl.JogVelocity(axis, velocity, hold_s)
        self._activate(jog)
        self._jogs[axis] = jog
        self._update_activity()
        return False

    def controllers_using(self, device: str) -> list[str]:
        return [name for name in self.loop.active if device in self._declared_devices(name)]

    def _declared_devices(self, name: str) -> set[str]:
        controller = self._controllers.get(name)
        return set(declaration_of(controller).devices) if controller is not None and name in self.loop.active else set()

    def _activate(self, controller) -> None:
        """Start ``controller`` in the loop, remembering the object by its name."""
        self.loop.activate(controller)
        self._controllers[declaration_of(controller).name] = controller

    def _switch(self, old, new) -> None:
        self.loop.switch(old, new)
        self._controllers[declaration_of(new).name] = new

    def stop_controllers_on(self, device: str) -> list[str]:
        """Deactivate (zero command) every controller that reads or writes ``device``."""
        stopped = []
        for name in list(self.loop.active):
            if self.loop.owner_of(device) == name or device in self._declared_devices(name):
                self.loop.deactivate(name)
                stopped.append(name)
        self._update_activity()
        return stopped

    def stop_motion(self, reason: str, *, quick: bool) -> None:
        """Stop every controller (quick: the drives' quick stop) and every drive's target."""
        self.loop.stop_all(reason=reason, quick=quick)
        moving = {what.partition(":")[2] for what in self._activities}    # table moves: "jog:<table>"
        for drv in self.rig.drives:
            if quick or drv.name in moving:
                with contextlib.suppress(Exception):
                    drv.quick_stop()
        self._update_activity()

    def estop(self, reason: str) -> None:
        self.state.estop(reason)      # first, so the stop below reads as part of the e-stop
        self.stop_motion(f"e-stop: {reason}", quick=True)
        self.status_changed()

    async def reset_devices(self) -> list[str]:
        """fault_reset every faulted drive; what is still faulted after it."""
        still = []
        for drv in self.rig.drives:
            if drv.fault is not None:
                try:
                    await drv.fault_reset()
                except (HandbusError, asyncio.TimeoutError) as exc:
                    still.append(f"{drv.name}: {exc}")
        for name, drv in self.rig.drivers.items():
            hb = self.rig.presence.get(name)
            if drv not in self.rig.drives and drv.fault is not None:
                still.append(f"{name}: {drv.fault}")
            elif drv not in self.rig.drives and hb is not None and hb.timeouts and not hb.alive:
                still.append(f"{name}: heartbeat still lost")
        self._pending_faults.clear()
        return still

    async def enable_table(self, table: BallScrewTable) -> None:
        if table.name not in self._homed:       # home once per daemon run: where the table stood
            await self.rig.enable(table, Mode.HOMING)
            await table.home(method=35)
            self._homed.add(table.name)
        await self.rig.enable(table, Mode.PROFILE_POSITION)

    def select_controller(self, name: str) -> bool:
        self.selected = name
        current = next((a for a in self.loop.active if a in ctl.CONTROLLERS), None)
        if current is None or current == name:
            self.status_changed()
            return False
        new = ctl.build(name, self.commands._gripper().name, self.commands._boards(), self.params, self.rig.period_s)
        self._switch(current, new)
        self.status_changed()
        return True

    def apply_params_live(self, changed: dict) -> list[str]:
        live = []
        for name in self.loop.active:
            c = self._controllers.get(name)
            if isinstance(c, ctl.ForceHold) and "force" in changed:
                c.reference = changed["force"]
                live.append(f"{name}.force")
            if isinstance(c, ctl.SlipGrasp):
                for key, attr in (("mu", "mu"), ("contact_force", "contact_force"), ("slip_gain", "slip_gain")):
                    if key in changed:
                        setattr(c.law, attr, changed[key])
                        live.append(f"{name}.{key}")
        return live

    async def grasp(self, gripper: ServoAmp, boards: tuple[str, ...], params: dict) -> dict:
        """Close on the object, then hand over (bumpless) to the selected controller."""
        for name in self.stop_controllers_on(gripper.name):
            log.info("grasp: stopped %s first", name)
        # Refuse unstable gains before anything moves.
        controller = ctl.build(self.selected, gripper.name, boards, params, self.rig.period_s)
        controller.check_stability(self.rig.period_s)
        close = ctl.CloseOnObject(gripper.name, boards, params["approach_speed"], params["touch_force"])
        self._activate(close)
        self._update_activity()
        # In rig time: an emulator on a loaded machine runs slower than the wall clock.
        deadline = self.sampler.rig_time + params["close_timeout"]
        while not close.touched:
            if close.name not in self.loop.active:
                raise CommandError("wrong_state", "grasp interrupted while closing (estop, fault or "
                                   "another command stopped it); the gripper is stopped")
            if self.sampler.rig_time > deadline:
                self.loop.deactivate(close)
                self._update_activity()
                raise asyncio.TimeoutError(f"the fingers did not touch anything within "
                                           f"{params['close_timeout']:g} s (touch = Fz > {params['touch_force']:g} N "
                                           f"on {', '.join(boards)}); gripper stopped. Nothing between the fingers? "
                                           f"Or a slow machine: handctl daemon set_params close_timeout=30")
            await asyncio.sleep(0.005)
        self._switch(close, controller)
        self._update_activity()
        self.status_changed()
        return {"controller": controller.name, "touched_at_position": round(gripper.position, 4),
                "force_target": params["force"] if controller.name == "force_servo" else None}

    # -- recording -------------------------------------------------------------------------
    async def start_recording(self, directory: Path | None) -> dict:
        if self.recorder is not None:
            raise CommandError("wrong_state", f"already recording into {self.recording_dir}; first: handctl daemon record_stop")
        Recorder = self._recorder_class
        if Recorder is None:
            raise CommandError("internal", f"recording is not available in this installation ({self._recorder_error})")
        base = directory or self.opts.record_dir or Path("recordings")
        if directory is None:
            base = Path(base) / time.strftime(f"{self.rig_id}-%Y%m%d-%H%M%S")
        base = Path(base)
        try:
            base.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CommandError("bad_params", f"record_start: cannot create {base}: {exc}") from None
        rec = Recorder(base, rig_name=self.rig_id)
        rec.on_behind = self.events.recorder_behind
        rec.start(self.rig.pump)
        self.recorder, self.recording_dir = rec, base
        self.status_changed()
        return {"dir": str(base), "recording": True}

    async def stop_recording(self) -> dict:
        rec = self.recorder
        if rec is None:
            raise CommandError("wrong_state", "not recording; first: handctl daemon record_start")
        self.recorder = None
        summary = await rec.stop()
        self.status_changed()
        return {"dir": str(self.recording_dir), "files": [str(f) for f in summary.files], "frames": summary.frames,
                "telemetry_rows": summary.telemetry_rows, "dropped": summary.dropped}

    # -- telemetry and events ----------------------------------------------------------------
    def _emit_telemetry(self, device: str, message: dict) -> None:
        self.link.publish_telemetry(device, message)
        rec = self.recorder
        if rec is not None:
            values = {}
            for k, v in message.items():
                if k in ("seq", "t"):
                    continue
                if isinstance(v, (bool, int, float)):
                    values[k] = v
                elif v is None:
                    values[k] = math.nan
            try:
                rec.telemetry(device, message["seq"], message["t"], values)
            except Exception:
                log.exception("recorder refused telemetry of %s", device)

    def _emit_event(self, kind: str, message: dict) -> None:
        self.link.publish_event(kind, message)

    def _on_fault(self, device: str, reason: str) -> None:
        self._pending_faults.append((device, reason))

    def _on_state(self, old: RigState, new: RigState, reason: str) -> None:
        if self.events is not None:
            self.events.emit("state", old=old.value, new=new.value, reason=reason)
        self.status_changed()

    # -- supervisor ------------------------------------------------------------------------
    async def _supervise(self) -> None:
        """Every 10 ms: faults -> fault state, expired jogs out of the loop, activity; every
        second: overruns, sensor faults, recorder health, the systemd watchdog."""
        next_poll = time.monotonic()
        while True:
            await asyncio.sleep(0.01)
            if self._pending_faults and self.state.state not in (RigState.OFFLINE,):
                faults, self._pending_faults = self._pending_faults, []
                if self.state.state not in (RigState.FAULT, RigState.ESTOP):
                    self.state.fault("; ".join(f"{d}: {r}" for d, r in faults))
                    self.stop_motion("device fault", quick=True)
            for axis, jog in list(self._jogs.items()):
                if jog.name not in self.loop.active:
                    del self._jogs[axis]
                elif jog.remaining_s < -2 * self.rig.period_s:   # it has commanded 0 for 2 periods
                    self.loop.deactivate(jog)
                    del self._jogs[axis]
            self._update_activity()
            now = time.monotonic()
            if now >= next_poll:
                next_poll = now + 1.0
                self.events.poll(self.loop.stats)
                if self.recorder is not None:
                    stats = self.recorder.stats()
                    if getattr(stats, "behind", False) and getattr(self.recorder, "on_behind", None) is None:
                        self.events.recorder_behind(stats)

    async def _watchdog(self, interval: float) -> None:
        while True:
            systemd.notify("WATCHDOG=1")
            await asyncio.sleep(interval)

    async def _run_loop(self) -> None:
        while True:
            try:
                await self.loop.run()
                return
            except asyncio.CancelledError:
                raise
            except Exception:
                log.exception("control loop ended by an error; restarting it")
                await asyncio.sleep(self.rig.period_s)

    # -- life cycle ------------------------------------------------------------------------
    def request_stop(self, reason: str = "stop requested") -> None:
        self.stop_reason = self.stop_reason or reason
        self._stop.set()

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, self.request_stop, sig.name)
        self.state.add_listener(self._on_state)
        try:
            starting = asyncio.create_task(self._start())
            stop_early = asyncio.create_task(self._stop.wait())
            await asyncio.wait({starting, stop_early}, return_when=asyncio.FIRST_COMPLETED)
            stop_early.cancel()
            if not starting.done():          # SIGTERM during bring-up: stop there
                starting.cancel()
                await asyncio.gather(starting, return_exceptions=True)
                return self.exit_code
            starting.result()
            log.info("hand-daemon: rig '%s' ready as '%s' on %s", self.spec.name, self.rig_id, self.link.url.redacted())
            systemd.notify("READY=1")
            interval = systemd.watchdog_interval_s()
            if interval:
                self._tasks.append(asyncio.create_task(self._watchdog(interval)))
            stop = asyncio.create_task(self._stop.wait())
            loop_task = self._tasks[0]
            await asyncio.wait({stop, loop_task}, return_when=asyncio.FIRST_COMPLETED)
            stop.cancel()
            if loop_task.done():
                self.stop_reason = self.stop_reason or "the control loop ended"
        finally:
            systemd.notify("STOPPING=1")
            await self._shutdown()
        return self.exit_code

    async def _start(self) -> None:
        url = await self._broker_url()
        self.link = MqttLink(url, self.rig_id, on_request=self.on_request, status=self.status, tls=self.opts.tls,
                             max_backoff_s=self.opts.max_backoff_s)
        self.link.start()
        self._load_recorder()        # before the rig: importing it (pyarrow) blocks the event loop
        spec = self.spec
        if self.opts.sim:
            self._sim = SimChild(self.spec.source, port=self.opts.sim_port)
            await self._sim.start()
            spec = relaxed_timers(spec.with_bus(**self._sim.bus_overrides).with_clock("free-running"))
        cfg = BusConfig.resolve(spec.bus, source=str(spec.source))
        self._lock = BusLock(bus_key(cfg.interface, cfg.channel, cfg.options), f"hand-daemon --rig {self.rig_id}")
        self._lock.acquire()
        self.rig = await Rig.open(spec, bus_config=cfg)
        await self.rig.bring_up(presence_timeout_s=self.opts.presence_timeout_s)
        devices = dict(self.rig.drivers)
        self.ticker = DaemonTicker(self.rig, self.opts.spin_s)
        self.loop = ControlLoop(devices, self.ticker, self.rig.period_s, bus_budget=rig_bus_budget(spec))
        rates = parse_rates(self.opts.telemetry_rates, {n.name: n.kind for n in spec.nodes})
        self.sampler = TelemetrySampler(self.rig, lambda: self.loop.stats, self.ticker, rates, self._emit_telemetry)
        self.events = EventSource(self.rig, self._emit_event, lambda: self.sampler.rig_time, self._on_fault)
        self.ticker.on_period = self.sampler.on_period
        self._tasks.append(asyncio.create_task(self._run_loop(), name="control-loop"))
        if self.opts.tare_at_start:
            await self._tare_all()
        self._tasks.append(asyncio.create_task(self._supervise(), name="supervisor"))
        if self.opts.record_dir is not None:
            await self.start_recording(Path(self.opts.record_dir))
        self.state.rig_up()
        self.status_changed()

    def _load_recorder(self) -> None:
        try:
            from handbus.recording import Recorder
        except ImportError as exc:
            self._recorder_class, self._recorder_error = None, str(exc)
        else:
            self._recorder_class, self._recorder_error = Recorder, None

    async def _tare_all(self) -> None:
        """Fingers open, nothing touching: zero the F/T boards and the tactile baselines. A
        sensor that cannot be zeroed now is logged and listed in ``info.untared`` but does
        not stop the daemon: the ``tare`` command can redo it later."""
        idle_s = self.sensor_idle_timeout_s
        names, jobs = [], []
        for name, drv in self.rig.drivers.items():
            if isinstance(drv, FtBoard):
                names.append(name)
                jobs.append(drv.tare(TARE_SAMPLES, progress=False, timeout_s=idle_s))
            elif isinstance(drv, TactileArray):
                names.append(name)
                jobs.append(drv.capture_baseline(BASELINE_IMAGES, progress=False, timeout_s=idle_s))
        for name, result in zip(names, await asyncio.gather(*jobs, return_exceptions=True)):
            if isinstance(result, Exception):
                log.warning("%s not zeroed at start (zero it: handctl daemon tare device=%s): %s", name, name, result)
                self.untared.append(name)

    async def _broker_url(self) -> BrokerUrl:
        url = self.opts.mqtt_url or os.environ.get("HANDBUS_MQTT_URL")
        if url:
            return parse_broker_url(url)
        from handbus.mqtt_broker import EmbeddedBroker   # imported only when needed
        self._broker = EmbeddedBroker("127.0.0.1", self.opts.broker_port, password_file=self.opts.broker_password_file,
                                      acl_file=self.opts.broker_acl_file)
        try:
            await self._broker.start()
        except OSError as exc:
            self._broker = None
            raise RuntimeError(f"embedded broker: {exc}; or use the broker already there with "
                               f"--mqtt mqtt://127.0.0.1:{self.opts.broker_port}") from None
        log.info("embedded broker on 127.0.0.1:%d", self._broker.port)
        return BrokerUrl("mqtt", "127.0.0.1", self._broker.port)

    async def _safe_stop(self) -> None:
        """Quick stop everything, then disable the drives while SYNC still flows."""
        if self.loop is None or self.rig is None:
            return
        self.stop_motion("daemon stopping", quick=True)
        await asyncio.sleep(0.1)
        for drv in self.rig.drives:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(drv.disable(), 2.0)

    async def _shutdown(self) -> None:
        steps = (self._safe_stop, self._stop_request_tasks, self._stop_recording_quietly, self._stop_loop,
                 self._close_rig, self._close_link, self._stop_children)
        for step in steps:
            try:
                await step()
            except Exception:
                log.exception("shutdown step %s failed", step.__name__)
                self.exit_code = self.exit_code or 0

    async def _stop_request_tasks(self) -> None:
        for task in list(self._request_tasks):
            task.cancel()
        await asyncio.gather(*self._request_tasks, return_exceptions=True)

    async def _stop_recording_quietly(self) -> None:
        if self.recorder is not None:
            summary = await self.stop_recording()
            log.info("recording closed: %s", summary)

    async def _stop_loop(self) -> None:
        if self.loop is not None:
            self.loop.stop()
        for task in self._tasks[1:]:
            task.cancel()
        if self._tasks:
            with contextlib.suppress(asyncio.TimeoutError, asyncio.CancelledError):
                await asyncio.wait_for(self._tasks[0], 2.0)
            await asyncio.gather(*self._tasks, return_exceptions=True)
        if self.loop is not None:
            self.loop.close()

    async def _close_rig(self) -> None:
        self.state.offline("daemon stopped")
        if self.sampler is not None:
            self.sampler.close()
        if self.events is not None:
            self.events.close()
        if self.rig is not None:
            await self.rig.close()
        if self._lock is not None:
            self._lock.release()

    async def _close_link(self) -> None:
        if self.link is not None:
            await self.link.close()

    async def _stop_children(self) -> None:
        if self._sim is not None:
            await self._sim.stop()
        if self._broker is not None:
            await self._broker.stop()
