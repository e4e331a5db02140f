"""hand-daemon's life cycle across its two threads (control_thread.py): start-up, the
supervisor, the systemd watchdog, fault recovery, and the safe stop.

Start: control thread up -> embedded broker process (if no --mqtt) -> MQTT link (main
thread; status offline until the rig is up) -> (--sim: hand-sim child, watched) -> on the
control thread: bus lock, Rig open + bring_up, the control loop, telemetry, events, F/T tare
and tactile baseline, supervisor -> state ready, READY=1.

Stop (SIGTERM/SIGINT, or an unrecoverable fault): STOPPING=1; on the control thread every
controller stopped with a quick stop of its axes, every drive quick-stopped then disabled
while the loop still sends SYNC, recording closed, rig closed; then on the main thread the
offline status published, the link closed, the child and the broker stopped.

Exit codes: 0 after SIGTERM/SIGINT; EXIT_UNRECOVERABLE (1) when the daemon cannot recover:
the emulator could not be restarted, the embedded broker process died, or the control loop
kept failing. The service manager restarts it then (Restart=on-failure).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import time
from pathlib import Path

from handbus.controllers.runtime import ControlLoop
from handbus.devices.ft_board import FtBoard
from handbus.devices.rig import Rig
from handbus.devices.tactile import TactileArray
from handbus.bus import BusConfig
from handbus.bus.bus_lock import BusLock, bus_key
from handbus.rig_binding import bound_roles
from handbus.realtime import pin_main_thread
from handbus.rig_budget import rig_bus_budget
from handbus.daemon import controllers as ctl
from handbus.daemon import systemd
from handbus.daemon.broker_process import BrokerProcess
from handbus.daemon.commands import error
from handbus.daemon.control_thread import Outbox
from handbus.daemon.events import EventSource
from handbus.daemon.link_process import LinkProcess, StopPipe
from handbus.daemon.mqtt_link import BrokerUrl, parse_broker_url
from handbus.daemon.node_recovery import RebootTracker
from handbus.daemon.sim_child import SimChild, relaxed_timers
from handbus.daemon.sim_recovery import SimWatch
from handbus.daemon.state_machine import RigState
from handbus.daemon.telemetry import TelemetrySampler, parse_rates
from handbus.daemon.idle_clock import IdleClock
from handbus.daemon.ticker import DaemonTicker

#: Free-running (--cycle-inputs this-sync): the longest a period waits for its SYNC's answers,
#: as a share of the period. They come within a few ms on the emulated bus; the rest of the
#: period is the cycle's. Late answers: the cycle runs on the latest values (info.sync.late_cycles).
INPUTS_WAIT_SHARE = 0.6

log = logging.getLogger(__name__)

TARE_SAMPLES = 100
BASELINE_IMAGES = 5
EXIT_UNRECOVERABLE = 1
#: The control loop's task may fail and be restarted this many times within LOOP_FAILURE_WINDOW_S
#: before the daemon gives up (exit 1): a loop that keeps failing is a bug, not a glitch.
LOOP_FAILURES_MAX = 5
LOOP_FAILURE_WINDOW_S = 10.0
#: How often the control thread refreshes info's snapshot (the main thread answers info from it).
INFO_REFRESH_S = 1.0


class DaemonLifecycle:
    """The half of Daemon that starts, supervises and stops it (mixed into Daemon)."""

    # -- unrecoverable --------------------------------------------------------------------
    def give_up(self, reason: str) -> None:
        """Any thread: the daemon cannot recover; stop safely and exit non-zero."""
        log.critical("hand-daemon cannot recover: %s; stopping (exit %d) for the service manager "
                     "to restart it", reason, EXIT_UNRECOVERABLE)
        self.exit_code = EXIT_UNRECOVERABLE
        self.stop_reason = self.stop_reason or f"cannot recover: {reason}"
        self._main_loop.call_soon_threadsafe(self._stop.set)

    def request_stop(self, reason: str = "stop requested") -> None:
        self.stop_reason = self.stop_reason or reason
        self._stop.set()

    # -- supervisor (control thread) ------------------------------------------------------
    async def _supervise(self) -> None:
        """Every 10 ms: faults -> fault state, expired jogs out of the loop, activity; every
        INFO_REFRESH_S: info's snapshot; every second: overruns, sensor faults, recorder health."""
        next_poll = next_info = time.monotonic()
        while True:
            await asyncio.sleep(0.01)
            self.control.beat()
            self._take_stop()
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
            self.update_clock()      # a drive disabled or enabled by itself (a watchdog, a fault)
            now = time.monotonic()
            if now >= next_info:
                next_info = now + INFO_REFRESH_S
                self.refresh_info()
            if now >= next_poll:
                next_poll = now + 1.0
                self.events.poll(self.loop.stats)
                if self.recorder is not None:
                    stats = self.recorder.stats()
                    if getattr(stats, "behind", False) and getattr(self.recorder, "on_behind", None) is None:
                        self.events.recorder_behind(stats)

    async def _run_loop(self) -> None:
        failures: list[float] = []
        while True:
            try:
                await self.loop.run()
                return
            except asyncio.CancelledError:
                raise
            except Exception:
                now = time.monotonic()
                failures = [t for t in failures if now - t < LOOP_FAILURE_WINDOW_S] + [now]
                if len(failures) > LOOP_FAILURES_MAX:
                    log.exception("control loop ended by an error, %d times in %g s", len(failures),
                                  LOOP_FAILURE_WINDOW_S)
                    self.give_up("the control loop keeps failing")
                    return
                log.exception("control loop ended by an error; restarting it")
                await asyncio.sleep(self.rig.period_s)

    # -- watchdog (main thread) -----------------------------------------------------------
    async def _watchdog(self, interval: float) -> None:
        """WATCHDOG=1 while both threads live: a control thread whose supervisor has not
        turned for two intervals is hung, and systemd should restart the daemon."""
        silent = False
        while True:
            stale = time.monotonic() - self.control.last_beat
            if stale < 2 * interval:
                systemd.notify("WATCHDOG=1")
                silent = False
            elif not silent:
                silent = True
                log.error("the control thread has not turned for %.1f s: no watchdog ping", stale)
            await asyncio.sleep(interval)

    # -- life cycle (main thread) ---------------------------------------------------------
    async def run(self) -> int:
        self._main_loop = loop = asyncio.get_running_loop()
        # The main thread shares the interpreter lock with the control thread: beside it on
        # the reserved core, a main thread preempted elsewhere while it holds the lock cannot
        # keep the control thread waiting (docs/design-decisions.md). Its children go back.
        pin_main_thread(self.opts.rt_cpus, "the daemon's main thread")
        self.outbox = Outbox(loop)
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, self.request_stop, sig.name)
        self.control.start()
        self.control.call_soon(self.state.add_listener, self._on_state)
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
                self._main_tasks.append(asyncio.create_task(self._watchdog(interval)))
            await self._stop.wait()
        finally:
            systemd.notify("STOPPING=1")
            await self._shutdown()
        return self.exit_code

    async def _start(self) -> None:
        url = await self._broker_url()
        # The MQTT session runs in a process of its own (link_process.py says why); its
        # e-stop byte comes straight to the control thread.
        self._stop_pipe = StopPipe(self.control.call_soon, self._stop_from_link)
        level = logging.getLogger().getEffectiveLevel()
        self.link = LinkProcess(url, self.rig_id, on_request=self.on_request, status=self._status_for_link,
                                tls=self.opts.tls, max_backoff_s=self.opts.max_backoff_s,
                                on_estop=lambda request: self.emergency_stop("cmd/estop"),
                                verbose=2 if level <= logging.DEBUG else 1 if level <= logging.INFO else 0,
                                stop_pipe=self._stop_pipe, started=self.started)
        self.link.start()
        self._load_recorder()        # before the rig: importing it (pyarrow) takes a while
        spec = self.spec
        if self.opts.sim:
            self._sim = SimChild(self.spec.source, port=self.opts.sim_port, clock=self.opts.sim_clock)
            await self._sim.start()
            spec = relaxed_timers(spec.with_bus(**self._sim.bus_overrides).with_clock(self.opts.sim_clock))
            self._sim_watch = SimWatch(self._sim, on_exit=self._on_sim_exit, on_restarted=self._on_sim_restarted,
                                       on_give_up=self.give_up)
            self._sim_watch.start()
        await self.control.run(self._start_rig(spec))

    def _on_sim_exit(self, reason: str) -> None:
        self.control.call_soon(self._sim_exited, reason + "; the daemon restarts it, then send reset")

    def _sim_exited(self, reason: str) -> None:
        """Control thread: the emulator's exit is a fault of the rig, and an event naming it
        (clients hear the cause before the nodes' heartbeats time out)."""
        if self.events is not None:
            self.events.emit("fault", device="hand-sim", reason=reason)
        self._on_fault("hand-sim", reason)

    def _on_sim_restarted(self, attempt: int) -> None:
        # call_soon passes positional arguments only (a keyword here raised TypeError inside
        # the watcher and ended it: a second kill went unseen).
        self.control.call_soon(self._sim_back, attempt)

    def _sim_back(self, attempt: int) -> None:
        if self.events is not None:
            self.events.emit("fault", device="hand-sim", reason=f"the emulator was restarted (try {attempt}): "
                             f"send reset")

    async def _start_rig(self, spec) -> None:
        """On the control thread: the rig, the loop and everything that reads the drivers."""
        cfg = BusConfig.resolve(spec.bus, source=str(spec.source))
        self._lock = BusLock(bus_key(cfg.interface, cfg.channel, cfg.options), f"hand-daemon --rig {self.rig_id}")
        self._lock.acquire()
        self.rig = await Rig.open(spec, bus_config=cfg)
        self.rig.produces_sync = True           # the ticker sends SYNC every period, either clock
        await self.rig.bring_up(presence_timeout_s=self.opts.presence_timeout_s)
        # the drive trains are known now (0x6091): a hand's controllers can be bound
        self.roles = bound_roles(spec, self.rig.drivers)
        self.reboots = RebootTracker(self.rig)
        self.reboots.mark_configured()
        self._watch_sensor_reboots()
        wait = INPUTS_WAIT_SHARE * self.rig.period_s if self.opts.cycle_inputs == "this-sync" else None
        self.ticker = DaemonTicker(self.rig, self.opts.spin_s, before_sync=self._take_stop,
                                   pacing=self.opts.pacing, inputs_wait_s=wait)
        fresh = self.inputs_fresh
        if ctl.why_not(ctl.entry_of(self.selected), self.roles, inputs_fresh=fresh):   # a hand has no force_servo
            self.selected = next((n for n in ctl.CONTROLLERS
                                  if not ctl.why_not(ctl.entry_of(n), self.roles, inputs_fresh=fresh)), self.selected)
        # Finger joints (role finger_joint: the three-finger hand) are torque-commanded, one RPDO2
        # each: the budget counts that, not the gripper's velocity RPDO1.
        budget = rig_bus_budget(spec, torque_commands=bool(self.roles.of("finger_joint")))
        self.loop = ControlLoop(dict(self.rig.drivers), self.ticker, self.rig.period_s, bus_budget=budget)
        rates = parse_rates(self.opts.telemetry_rates, {n.name: n.kind for n in spec.nodes})
        self.sampler = TelemetrySampler(self.rig, lambda: self.loop.stats, self.ticker, rates, self._emit_telemetry)
        self.events = EventSource(self.rig, self._emit_event, lambda: self.sampler.rig_time, self._on_fault)
        self.ticker.on_period = self.sampler.on_period
        self.idle_clock = IdleClock(self.ticker, self.rig.period_s, self.sampler.decimations, self.opts.idle_rate_hz)
        if self.opts.foxglove is not None:
            from handbus.daemon.live_view import LiveView
            self.live_view = LiveView(self, self.opts.foxglove)
            self.live_view.start()
        self._tasks.append(asyncio.create_task(self._run_loop(), name="control-loop"))
        if self.opts.tare_at_start:
            await self._tare_all()
        self._tasks.append(asyncio.create_task(self._supervise(), name="supervisor"))
        if self.opts.record_dir is not None:
            await self.start_recording(Path(self.opts.record_dir))
        self.state.rig_up()
        self.status_changed()

    def _watch_sensor_reboots(self) -> None:
        """A sensor's boot-up heartbeat faults the rig as a drive's does (the drive drivers
        latch it themselves): its stream and configuration are gone until ``reset``."""
        for name, drv in self.rig.drivers.items():
            if drv in self.rig.drives:
                continue
            hb = self.rig.presence[name]
            hb.on_boot_up = lambda n=name, nid=hb.node_id: self._on_fault(
                n, f"node {nid} rebooted (boot-up heartbeat): send reset to configure and start it again")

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
        from handbus.daemon.credentials import daemon_credential
        daemon = daemon_credential()      # this run's own account on its broker (embedded_setup.py)
        broker = BrokerProcess(daemon, self.opts.broker_port, password_file=self.opts.broker_password_file,
                               acl_file=self.opts.broker_acl_file)
        try:
            await broker.start()
        except RuntimeError as exc:
            raise RuntimeError(f"{exc}; or use the broker already there with "
                               f"--mqtt mqtt://USER:PASS@127.0.0.1:{self.opts.broker_port}") from None
        self._broker = broker
        self._main_tasks.append(asyncio.create_task(self._watch_broker(broker)))
        log.info("embedded broker on 127.0.0.1:%d (pid %d)", broker.port, broker.pid)
        return BrokerUrl("mqtt", "127.0.0.1", broker.port, daemon.username, daemon.password)

    async def _watch_broker(self, broker: BrokerProcess) -> None:
        await broker.exited.wait()
        if not self._stop.is_set():
            self.give_up("the embedded broker process died: nobody can reach the daemon")

    # -- stop ----------------------------------------------------------------------------
    async def _shutdown(self) -> None:
        if self.control.running:
            try:
                await asyncio.wait_for(self.control.run(self._shutdown_rig()), 30.0)
            except Exception:
                log.exception("stopping the rig failed")
        self.control.stop()
        self.outbox.flush()
        for step in (self._stop_main_tasks, self._close_link, self._stop_children):
            try:
                await step()
            except Exception:
                log.exception("shutdown step %s failed", step.__name__)

    async def _shutdown_rig(self) -> None:
        steps = (self._safe_stop, self._stop_request_tasks, self._stop_recording_quietly, self._stop_loop,
                 self._close_rig)
        for step in steps:
            try:
                await step()
            except Exception:
                log.exception("shutdown step %s failed", step.__name__)

    async def _safe_stop(self) -> None:
        """Quick stop everything, then disable the drives while SYNC still flows."""
        if self.loop is None or self.rig is None:
            return
        self.stop_motion("daemon stopping", quick=True)
        await asyncio.sleep(0.1)
        for drv in self.rig.drives:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(drv.disable(), 2.0)

    async def _stop_request_tasks(self) -> None:
        for request, _params in self._requests.take_all():     # queued, not started: still one reply
            self.outbox.post(self._send_reply, request,
                             error("wrong_state", f"{request.name}: the daemon is stopping; it was not run"))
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
        if self.live_view is not None:
            self.live_view.close()
        if self.sampler is not None:
            self.sampler.close()
        if self.events is not None:
            self.events.close()
        if self.rig is not None:
            await self.rig.close()
        if self._lock is not None:
            self._lock.release()

    async def _stop_main_tasks(self) -> None:
        for task in self._main_tasks:
            task.cancel()
        await asyncio.gather(*self._main_tasks, return_exceptions=True)

    async def _close_link(self) -> None:
        if self.link is not None:
            await self.link.close()

    async def _stop_children(self) -> None:
        if self._sim_watch is not None:
            await self._sim_watch.stop()
        if self._sim is not None:
            await self._sim.close()
        if self._broker is not None:
            await self._broker.stop()
