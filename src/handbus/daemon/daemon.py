"""hand-daemon's API-facing half: the rig's state, status and info, requests, motion,
recording, telemetry and events. Its life cycle (start-up, supervisor, recovery, the safe
stop) is lifecycle.py, mixed in; so is its motion (what runs, stopping it, the e-stop, reset,
controller selection, the grasp), motion.py.

Two threads (control_thread.py) and a link process: the rig, the control loop, telemetry
sampling and every command's handler run on the control thread's event loop; the pipe to
the MQTT link's process (link_process.py: the session, paho, JSON), the recorder's
telemetry rows, the emulator child and the embedded broker's process are the main
thread's. ``info`` is answered from the control thread's snapshot, by the link process
(link_child.py) or, until it has one, on the main thread. A request is decoded and checked
against the schema on the main thread (``CommandHandlers.parse``), handed to the control
thread (``ControlThread.call_soon``), executed there, and its reply handed back through the
``Outbox``. So the control loop never waits on the network: a flood of MQTT traffic costs
it at most the GIL's switch interval, and the embedded broker runs in a process of its own.

Threading rules for code here: methods called by the link (``on_request``,
``emergency_stop``, ``_status_for_link``) run on the main thread and only post to the
control thread; everything else runs on the control thread and reaches the link only
through ``self.outbox.post``. The jog is a dead-man inside the loop (controllers.py).

The e-stop goes ahead of all that: the link calls ``emergency_stop`` the moment it receives
anything on cmd/estop, before the payload is decoded; it trips ``stop_signal``
(stop_signal.py), which the control thread takes first in every entry point (its wake-up,
each tick just before SYNC, each request about to run), so the quick stop is never queued
behind a request. The estop's reply (ok, plus a warning about a bad payload) comes after.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from handbus.controllers.runtime import ControlLoop
from handbus.protocol.cia402 import PowerState
from handbus.devices.rig import Rig
from handbus.bus.bus_lock import BusLock
from handbus.rig_binding import bound_roles
from handbus.realtime import env_cpus, env_priority
from handbus.rig_file import load_rig
from handbus.daemon.api import topics
from handbus.daemon import controllers as ctl
from handbus.daemon.commands import CommandError, CommandHandlers, error, ok
from handbus.daemon.control_thread import ControlThread, Outbox
from handbus.daemon.events import EventSource
from handbus.daemon.idle_clock import DEFAULT_IDLE_RATE_HZ, IdleClock
from handbus.daemon.lifecycle import DaemonLifecycle
from handbus.daemon.motion import DaemonMotion
from handbus.daemon.link_process import LinkProcess
from handbus.daemon.mqtt_link import Request, TlsOptions
from handbus.daemon.node_recovery import RebootTracker
from handbus.daemon.recording_paths import recording_dir
from handbus.daemon.request_queue import RequestQueue
from handbus.daemon.sim_child import SimChild
from handbus.daemon.sim_recovery import SimWatch
from handbus.daemon.state_machine import RigState, StateMachine
from handbus.daemon.ticker import DaemonTicker
from handbus.daemon.stop_signal import StopSignal
from handbus.daemon.telemetry import TelemetrySampler

log = logging.getLogger(__name__)

#: Requests handed to the control thread and not answered yet, beyond which a new one is
#: answered ``busy`` on the main thread: a flood queues here, never in the control loop.
MAX_REQUESTS_IN_FLIGHT = 256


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
    spin_s: float = 0.0005              # --pacing spin only: yield-spin before each deadline
    pacing: str = "timerfd"             # how the loop is clocked (timer_ticker.PACING_MODES)
    max_backoff_s: float = 5.0
    sim_port: int | None = None        # --sim: the hand-sim child's udp_multicast port (None: a free one)
    sim_clock: str = "free-running"    # --sim: the emulator's clock (sim_child.SIM_CLOCKS)
    #: --cycle-inputs: free-running, a period's cycle reads the state its own SYNC sampled
    #: ("this-sync": it waits for the answers) or the latest there is ("latest": the last SYNC's)
    cycle_inputs: str = "this-sync"
    foxglove: object | None = None     # --foxglove: live_view.LiveViewOptions (None: no live view)
    recordings_dir: Path | None = None  # record_start writes only under it (default --record, else ./recordings)
    rt_priority: int | None = field(default_factory=env_priority)   # control thread SCHED_FIFO
    rt_cpus: frozenset[int] | None = field(default_factory=env_cpus)  # control thread pinned (HANDBUS_RT_CPUS)
    idle_rate_hz: float = DEFAULT_IDLE_RATE_HZ   # --idle-rate: the slowest an idle rig's loop ticks (0: never)


class Daemon(DaemonLifecycle, DaemonMotion):
    def __init__(self, options: DaemonOptions):
        self.opts = options
        self.spec = load_rig(options.rig_path)
        self.rig_id = topics.check_rig_id(options.rig_id or self.spec.name)
        self.state = StateMachine()
        self.params = {name: p.default for name, p in ctl.PARAMS.items()}
        self.roles = bound_roles(self.spec)     # which nodes are the gripper, the fingertips...
        self.selected = "force_servo"
        self.commands = CommandHandlers(self)
        self.rig: Rig | None = None
        self.loop: ControlLoop | None = None
        self.ticker: DaemonTicker | None = None
        self.idle_clock: IdleClock | None = None    # the loop's stride while the rig is idle
        self.sampler: TelemetrySampler | None = None
        self.events: EventSource | None = None
        self.link: LinkProcess | None = None       # the MQTT session, in its own process
        self.control = ControlThread(rt_priority=options.rt_priority, rt_cpus=options.rt_cpus)
        self.stop_signal = StopSignal(self.control.call_soon)   # link -> control thread, first
        self.stop_signal.on_wake = self._take_stop
        self.outbox: Outbox | None = None          # set by run(): control thread -> main thread
        self._main_loop: asyncio.AbstractEventLoop | None = None
        self._main_tasks: list[asyncio.Task] = []
        self._status_snapshot: dict | None = None
        self._in_flight = 0                        # requests handed to the control thread, unanswered
        self.reboots: RebootTracker | None = None
        self._sim_watch: SimWatch | None = None
        self.recorder = None
        self.recording_dir: Path | None = None
        self.live_view = None              # daemon/live_view.py, with --foxglove
        self._broker = None
        self._recorder_class = None
        self._recorder_error: str | None = "not loaded"
        self._sim: SimChild | None = None
        self._lock: BusLock | None = None
        self._stop = asyncio.Event()
        self._tasks: list[asyncio.Task] = []
        self._request_tasks: set[asyncio.Task] = set()
        self._requests = RequestQueue(self._start_request)    # control thread: a few per turn
        self._stop_pipe = None         # link_process.StopPipe: the link's e-stop byte, read here
        self._info_static: tuple[object, dict] | None = None  # (the rig it describes, its part of info)
        #: info as the control thread last saw it (refresh_info): the main thread answers info
        #: from it, so a client polling info costs the control loop nothing per request.
        self._info_snapshot: dict | None = None
        self._pending_faults: list[tuple[str, str]] = []
        self._jogs: dict[str, ctl.JogVelocity] = {}
        self._release_task: asyncio.Task | None = None     # a hand letting go (motion.hand_release)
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

    def rig_idle(self) -> bool:
        """Nothing can move and nothing needs the control rate (idle_clock.py): ready, every
        drive disabled, nothing recording, no request being served."""
        if self.state.state != RigState.READY or self.recorder is not None or self._request_tasks:
            return False
        return not any(d.power_state == PowerState.OPERATION_ENABLED for d in self.rig.drives)

    def update_clock(self) -> None:
        """Control thread: the loop's stride for what the rig does now (at each status change,
        each request, and every supervisor turn)."""
        if self.idle_clock is not None and self.rig is not None:
            self.idle_clock.update(self.rig_idle())

    def status_changed(self) -> None:
        """Control thread: snapshot the status here, where it changes, and publish it there."""
        self.update_clock()
        snapshot = self.status()
        self._status_snapshot = snapshot
        self.refresh_info()
        if self.outbox is not None:
            self.outbox.post(self._publish_status)

    def _publish_status(self) -> None:
        if self.link is not None:
            self.link.status_changed()

    def _status_for_link(self) -> dict:
        """Main thread (the link, on every (re)connect and change): the latest snapshot."""
        snapshot = self._status_snapshot or self.status()
        return {**snapshot, "time": round(time.time(), 3)}

    @property
    def inputs_fresh(self) -> bool:
        """The loop's cycle reads the state its own SYNC sampled: lock-step, or free-running
        waiting for each SYNC's answers (DaemonTicker.inputs_wait_s)."""
        return self.rig is not None and (self.rig.lock_step or self.ticker.inputs_wait_s is not None)

    @property
    def sim_child(self) -> SimChild | None:
        """The hand-sim child under --sim (its control socket loads the emulated sensors), else None."""
        return self._sim

    def info(self) -> dict:
        """The rig's description and state. What changes only with the rig (the controllers
        it can serve, the parameter specs, its roles and clock) is built once per rig. Called
        by ``refresh_info`` (the snapshot clients are answered from) and the info command."""
        nodes = []
        for node in self.spec.nodes:
            drv = self.rig.drivers[node.name]
            hb = self.rig.presence.get(node.name)
            identity = {}
            if getattr(drv, "identity", None) is not None:     # read again when a node reboots
                i = drv.identity
                identity = {"vendor_id": i.vendor_id, "product_code": i.product_code, "revision": i.revision,
                            "serial": i.serial}
            elif getattr(drv, "serial", None) is not None:
                identity = {"serial": drv.serial}
            nodes.append({"name": node.name, "kind": node.kind, "node_id": node.node_id,
                          "nmt_state": hb.state.name if hb is not None and hb.state is not None else None,
                          "identity": identity, "fault": getattr(drv, "fault", None)})
        return {**self._static_info(), "nodes": nodes,
                "state": self.state.state.value, "reason": self.state.reason,
                "selected_controller": self.selected, "active": list(self.loop.active),
                "params": dict(self.params),
                "pacing": self.ticker.pacing if self.ticker is not None else None,
                "sync": {"syncs": self.rig.sync_stats.syncs, "late_cycles": self.rig.sync_stats.late_cycles,
                         "step_timeouts": self.rig.sync_stats.step_timeouts,
                         "inputs_wait_s": self.ticker.inputs_wait_s if self.ticker is not None else None},
                "telemetry_rates": self.sampler.effective_rates(),
                "recording": self.recording_dir is not None and self.recorder is not None,
                "untared": list(self.untared), **self._link_info()}

    def _link_info(self) -> dict:
        """info's part that the main thread owns (the link's counters, the uptime)."""
        return {"mqtt": dict(self.link.stats) if self.link is not None else {},
                "uptime_s": round(time.time() - self.started, 1)}

    def refresh_info(self) -> None:
        """Control thread: take info's snapshot now (after each command, each status change,
        and every INFO_REFRESH_S from the supervisor), for the link process and the main
        thread to answer info from."""
        if self.rig is not None and self.loop is not None and self.sampler is not None:
            snapshot = self.info()
            del snapshot["mqtt"], snapshot["uptime_s"]
            self._info_snapshot = snapshot
            if self.outbox is not None and self.link is not None:
                # the link's process answers info from it; in the outbox's order, so it is
                # there before the reply of the command that changed it
                self.outbox.post(self.link.push_info, snapshot)

    def _static_info(self) -> dict:
        """info's part that only a new rig changes (rebuilt after the emulator restarts)."""
        if self._info_static is not None and self._info_static[0] is self.rig:
            return self._info_static[1]
        static = {"api": topics.API_VERSION, "rig": self.rig_id, "rig_name": self.spec.name,
                  "controllers": [{"name": n, "description": d} for n, d in ctl.CONTROLLERS.items()
                                  if not ctl.why_not(ctl.entry_of(n), self.roles, inputs_fresh=self.inputs_fresh)],
                  "roles": self.roles.describe(),
                  "param_specs": [p.describe() for p in ctl.PARAMS.values()],
                  "period_s": self.rig.period_s, "clock": self.rig.spec.clock.mode, "sim": self.opts.sim,
                  "pid": os.getpid()}
        self._info_static = (self.rig, static)
        return static

    # -- requests --------------------------------------------------------------------------
    def on_request(self, request: Request) -> None:
        """Main thread (the link's reader): exactly one reply per request, with a code of
        docs/mqtt_api.md, whatever the payload. An estop already stopped the rig when the
        link received it (``emergency_stop``); here it is only answered. A request whose
        Response Topic is outside this rig's ``reply/`` is not run (nothing is written
        there); a retained command is refused (``retained``) and never runs, the empty
        message that clears one included. The rest is decoded and checked here; only a valid
        one goes to the control thread, and only while fewer than MAX_REQUESTS_IN_FLIGHT
        wait there (else ``busy``; an estop is never refused for that)."""
        name = request.name
        if name == "estop":
            if not request.stopped:       # the link's stop-first path did not run (or failed)
                self.emergency_stop("cmd/estop")
            reason, warnings = self.commands.estop_check(request.payload, retained=request.retained)
            self.control.call_soon(self._answer_estop, request, reason, warnings)
            return
        if request.response_topic is not None and not topics.is_reply_topic(self.rig_id, request.response_topic):
            self._refused(name, "bad_params", f"{name[:64]} not run: its Response Topic "
                          f"{request.response_topic[:80]!r} is not under {topics.reply(self.rig_id)}/; the "
                          f"daemon replies only there")
            return
        if request.retained:
            what = "an empty retained message (a clear)" if not request.payload else "a retained message"
            self.link.reply(request, self._refused(
                name, "retained", f"{name[:64]} refused: it came as {what}, and retained commands never run "
                f"(the broker would replay them to the next daemon that subscribes); publish commands without "
                f"the retain flag, and clear this one with mosquitto_pub -r -n -t "
                f"{topics.command(self.rig_id, name[:64])}"))
            return
        params, refusal = self.commands.parse(name, request.payload)
        if refusal is None and name == "info" and self._info_snapshot is not None:
            # Read-only and answered here, from the control thread's last snapshot (taken after
            # every command and status change): polling info costs the loop nothing. The link
            # process answers it itself once it has the snapshot (link_child.py).
            self.link.reply(request, ok({**self._info_snapshot, **self._link_info()}))
            return
        if refusal is None and self._in_flight >= MAX_REQUESTS_IN_FLIGHT:
            refusal = error("busy", f"{name} refused: {self._in_flight} requests are still being "
                            f"served; retry later (estop is always accepted)")
        if refusal is not None:
            self.link.reply(request, refusal)
            return
        self._in_flight += 1
        self.control.call_soon(self._requests.put, (request, params))

    def _refused(self, name: str, code: str, message: str) -> dict:
        """Main thread: a request refused before it reached the control thread, as an event
        (``refused``) and a log line; the error reply."""
        sampler = self.sampler
        self.link.publish_event("refused", {"kind": "refused", "time": round(time.time(), 3),
                                            "t": round(sampler.rig_time, 6) if sampler is not None else 0.0,
                                            "command": name[:64], "code": code, "message": message})
        log.warning("refused %s: %s", name[:64], message)
        return error(code, message)

    # -- the e-stop --------------------------------------------------------------------------
    def emergency_stop(self, source: str) -> None:
        """Any thread, before anything is parsed (the MQTT link calls it from its receive
        path for anything on cmd/estop): the e-stop is latched in ``self.stop_signal`` and
        the control thread woken for it. The first thing the control thread runs after it
        (that wake-up, a tick of the loop just before its SYNC, or a request about to start)
        quick-stops every drive: nothing queued there before it runs first (stop_signal.py)."""
        self.stop_signal.trip(source)

    def _stop_from_link(self) -> None:
        """Control thread: the link process's e-stop byte (link_process.StopPipe): latched and
        acted on here and now."""
        self.emergency_stop("cmd/estop")
        self._take_stop()

    def _take_stop(self) -> None:
        """Control thread: act on an e-stop signalled and not acted on yet (cheap when none)."""
        if self.stop_signal.pending:
            sources = self.stop_signal.take()
            if sources:
                self.estop(", ".join(dict.fromkeys(sources)))

    def _answer_estop(self, request: Request, reason: str | None, warnings: list[str]) -> None:
        """Control thread, after the stop: the estop's reply (ok, the state, warnings)."""
        if self._stop_pipe is not None:
            self._stop_pipe.drain()      # the link's stop byte, if this turn has not read it yet
        self._take_stop()
        try:
            reply = self.commands.estop_result(reason, warnings)
        except Exception as exc:         # a bug: the rig is stopped all the same, and one reply goes
            log.exception("answering an estop failed")
            reply = error("internal", f"estop: the rig is stopped, but the reply failed: {type(exc).__name__}: {exc}")
        self.outbox.post(self.link.reply, request, reply)

    def _start_request(self, item: tuple[Request, dict]) -> None:
        """Control thread, from ``self._requests`` (a few per turn of its loop)."""
        request, params = item
        self._take_stop()            # an estop that arrived meanwhile goes first
        task = asyncio.create_task(self._serve_request(request, params))
        self._request_tasks.add(task)
        task.add_done_callback(self._request_done)
        self.update_clock()          # at the control rate while it runs (a tare's samples)

    def _request_done(self, task: asyncio.Task) -> None:
        self._request_tasks.discard(task)
        self.update_clock()

    async def _serve_request(self, request: Request, params: dict) -> None:
        """Control thread: execute, then hand the reply to the main thread to send."""
        reply = None
        try:
            self._take_stop()
            if self.rig is None or self.loop is None:
                reply = error("wrong_state", f"{request.name}: the rig is still coming up (state "
                              f"{self.state.state.value}); retry when status says ready")
            else:
                reply = await self.commands.execute(request.name, params)
        except asyncio.CancelledError:
            reply = error("wrong_state", f"{request.name}: the daemon is stopping; nothing more was done")
            raise
        except Exception as exc:          # a bug: still one answer
            log.exception("serving %s failed", request.name)
            reply = error("internal", f"{request.name}: internal error {type(exc).__name__}: {exc}")
        finally:
            if request.name != "info":
                try:
                    self.refresh_info()          # what the command changed is in the next info
                except Exception:
                    log.exception("refreshing info failed")
            self.outbox.post(self._send_reply, request, reply)

    def _send_reply(self, request: Request, reply: dict | None) -> None:
        """Main thread: the reply goes out (encoded here, by the link)."""
        self._in_flight -= 1
        if reply is not None:
            log.debug("%s -> %s", request.name, reply)
            self.link.reply(request, reply)
    # -- recording -------------------------------------------------------------------------
    async def start_recording(self, directory: Path | None = None, fmt: str = "blf", *,
                              requested: str | None = None) -> dict:
        """Record into ``directory`` (the command line's --record: trusted as given) or, for a
        client's record_start, into ``requested`` under the recording directory only."""
        if self.recorder is not None:
            raise CommandError("wrong_state", f"already recording into {self.recording_dir}; first: handctl daemon record_stop")
        Recorder = self._recorder_class
        if Recorder is None:
            raise CommandError("internal", f"recording is not available in this installation ({self._recorder_error})")
        if directory is None:
            root = self.opts.recordings_dir or self.opts.record_dir or Path("recordings")
            base = recording_dir(root, requested, time.strftime(f"{self.rig_id}-%Y%m%d-%H%M%S"))
        else:
            base = Path(directory)
            try:
                base.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise CommandError("bad_params", f"record_start: cannot create {base}: {exc}") from None
        from handbus.daemon.recording_formats import make_recorder
        try:
            rec = make_recorder(self, fmt, base, Recorder)
        except ImportError as exc:
            raise CommandError("internal", str(exc)) from None
        rec.on_behind = self.events.recorder_behind
        rec.start(self.rig.pump)
        self.recorder, self.recording_dir = rec, base
        self.status_changed()
        return {"dir": str(base), "recording": True, "format": fmt}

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
        """Control thread (the sampler, each tick): encoding and recording are the main thread's."""
        self.outbox.post(self._telemetry_out, device, message)

    def _telemetry_out(self, device: str, message: dict) -> None:
        self.link.publish_telemetry(device, message)
        if self.live_view is not None:
            self.live_view.offer(device, message)
        rec = self.recorder
        whole = getattr(rec, "takes_whole_messages", False)     # MCAP: the strings and rate tables too
        if rec is not None:
            values = {}
            for k, v in message.items():
                if k in ("seq", "t"):
                    continue
                if whole or isinstance(v, (bool, int, float)):
                    values[k] = v
                elif v is None:
                    values[k] = math.nan
            try:
                rec.telemetry(device, message["seq"], message["t"], values)
            except Exception:
                log.exception("recorder refused telemetry of %s", device)

    def _emit_event(self, kind: str, message: dict) -> None:
        self.outbox.post(self.link.publish_event, kind, message)

    def _on_fault(self, device: str, reason: str) -> None:
        self._pending_faults.append((device, reason))

    def _on_state(self, old: RigState, new: RigState, reason: str) -> None:
        if self.events is not None:
            self.events.emit("state", old=old.value, new=new.value, reason=reason)
        self.status_changed()
