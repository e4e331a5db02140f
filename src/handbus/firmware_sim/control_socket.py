"""hand-sim's control socket: test loads on the emulated sensors, asked for by another process.

A tool running in the same process as the emulator applies known loads itself
(handbus.calibration.load_appliers.EmulatedFtLoads). Behind `hand-daemon --sim` the
emulator is a child process, so the daemon asks it through this socket instead:

    hand-sim --rig rigs/reference.toml --control-socket /tmp/hand-sim-x/control.sock

A Unix stream socket, one JSON object per line each way (request, then its reply):

    {"op": "ft_load", "node": "ft_left", "wrench": [0, 0, 20, 0, 0, 0]}
        -> {"ok": true, "node": "ft_left", "wrench": [...], "sim_time": 12.345}
    {"op": "ft_unload", "node": "ft_left"}  -> {"ok": true, "node": "ft_left", "wrench": [0,...], "sim_time": ...}
    {"op": "arm_move", "height": 0.02, "time_s": 1.5}
        -> {"ok": true, "arm_position": 0.02, "object_position": [x, y, z], "sim_time": ...}
    {"op": "wall", "face": [x, y, z], "normal": [nx, ny, nz], "clear_object": true}
        -> {"ok": true, "face": [...], "sim_time": ...}
    {"op": "ping"}                           -> {"ok": true, "sim_time": ...}
    anything wrong                           -> {"ok": false, "error": "<what and what to do>"}

The load is a handbus.firmware_sim.world.test_loads.FtTestLoad at the node's ``sim.site``: a load
frame across the sensor. FtTestLoad takes the world's lock, so applying it from this
socket's thread is as safe as from the tool's thread in process. A reply is sent only once
the world has stepped ``settle_s`` of simulated time past the change, so every sample the
board takes after the reply already feels the new load (the fingertip spring settles in a
few milliseconds) and the frames sampled before it are already on the bus.

``arm_move`` moves the manipulator the three-finger hand hangs on (not on the hand's bus:
the paper's arm has its own controller) to ``height`` m above home over ``time_s``
(HandWorld.move_arm, the lift's cosine profile), answered ``settle_s`` after the move ends
with where the arm and the object (ground truth: held, it rose with the hand) are, and each
pad's contact force. ``wall`` puts the hand's wall plate with its face at ``face``, facing
against ``normal`` (a fingertip pushing along ``normal`` meets it), and with
``clear_object`` moves the grasp object out of the fingers' way.
"""

from __future__ import annotations

import json
import logging
import math
import os
import socketserver
import threading
import time
from pathlib import Path

from handbus.firmware_sim.world.test_loads import FtTestLoad

log = logging.getLogger(__name__)

#: Simulated time the world steps after a load change before the reply goes out.
SETTLE_S = 0.02
#: How long (wall) a reply may wait for that: a stalled physics thread is an error, not a hang.
SETTLE_TIMEOUT_S = 10.0
MAX_LINE = 64 * 1024
#: The longest arm move, and the wall time allowed per simulated second of one (an emulator
#: on a loaded machine runs slower than real time).
MAX_ARM_MOVE_S = 20.0
ARM_WALL_PER_SIM_S = 10.0
#: The hand's pads (contact forces in arm_move's reply) and where ``wall`` puts the object.
PADS = ("thumb", "index", "middle")
OUT_OF_THE_WAY = (0.12, 0.12, 0.05)


class ControlError(Exception):
    """A request the socket refuses; the message goes back to the client."""


class ControlSocket:
    """Serves the requests of the module doc on ``path`` for the F/T nodes of ``spec``."""

    def __init__(self, path: str | Path, spec, world, *, settle_s: float = SETTLE_S):
        self.path = Path(path)
        self.world = world
        self.settle_s = float(settle_s)
        self._sites = {n.name: n.sim.get("site", n.name) for n in spec.nodes if n.kind == "ft_board"}
        self._loads: dict[str, FtTestLoad] = {}
        self._lock = threading.Lock()           # one request changes the loads at a time
        self._server: socketserver.ThreadingUnixStreamServer | None = None
        self._thread: threading.Thread | None = None

    # -- life cycle ---------------------------------------------------------------------
    def start(self) -> "ControlSocket":
        if self.path.exists():
            self.path.unlink()                  # a stale socket of a killed run
        control = self

        class Handler(socketserver.StreamRequestHandler):
            def handle(self) -> None:
                while line := self.rfile.readline(MAX_LINE):
                    reply = control.handle_line(line)
                    self.wfile.write(json.dumps(reply).encode() + b"\n")
                    self.wfile.flush()

        server = socketserver.ThreadingUnixStreamServer(str(self.path), Handler)
        server.daemon_threads = True
        os.chmod(self.path, 0o600)              # only this user may load the sensors
        self._server = server
        self._thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1},
                                        name="hand-sim-control", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
        with self._lock:
            for load in self._loads.values():
                load.close()
            self._loads.clear()
        if self.path.exists():
            self.path.unlink()

    # -- requests -----------------------------------------------------------------------
    def handle_line(self, line: bytes) -> dict:
        try:
            request = json.loads(line)
            if not isinstance(request, dict):
                raise ControlError(f"a request is a JSON object, got {type(request).__name__}")
            return {"ok": True, **self.handle(request)}
        except json.JSONDecodeError as exc:
            return {"ok": False, "error": f"not JSON ({exc}): send one JSON object per line"}
        except (ControlError, ValueError) as exc:
            return {"ok": False, "error": str(exc)}
        except Exception as exc:                # keep serving; the client sees what broke
            log.exception("control request %r failed", line[:200])
            return {"ok": False, "error": f"internal error {type(exc).__name__}: {exc}"}

    def handle(self, request: dict) -> dict:
        op = request.get("op")
        if op == "ping":
            return {"sim_time": round(self.world.time, 6)}
        if op == "ft_load":
            return self._set(request.get("node"), _wrench(request.get("wrench")))
        if op == "ft_unload":
            return self._set(request.get("node"), None)
        if op == "arm_move":
            return self._move_arm(request.get("height"), request.get("time_s"))
        if op == "wall":
            return self._wall(_vector(request.get("face"), "face"), _vector(request.get("normal"), "normal"),
                              bool(request.get("clear_object", False)))
        raise ControlError(f"unknown op {op!r}: ops are ping, ft_load, ft_unload, arm_move, wall")

    def _wall(self, face: list[float], normal: list[float], clear_object: bool) -> dict:
        if not callable(getattr(self.world, "place_wall", None)):
            raise ControlError("this rig's world has no wall to place (the three-finger hand's has)")
        n = [v / math.sqrt(sum(c * c for c in normal) or 1.0) for v in normal]
        with self._lock:
            half = self.world.wall_half_thickness()
            self.world.place_wall([f + half * c for f, c in zip(face, n)], normal=[-c for c in n])
            if clear_object:
                self.world.place_object(OUT_OF_THE_WAY)
            now = self._settle(self.world.time)
        return {"face": [round(v, 6) for v in face], "sim_time": round(now, 6)}

    def _move_arm(self, height, time_s) -> dict:
        if not callable(getattr(self.world, "move_arm", None)):
            raise ControlError("this rig's world has no manipulator arm to move (the three-finger hand's has)")
        for name, value in (("height", height), ("time_s", time_s)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ControlError(f"{name} must be a finite number, got {value!r}")
        if not 0.0 < time_s <= MAX_ARM_MOVE_S:
            raise ControlError(f"time_s must be in (0, {MAX_ARM_MOVE_S:g}] s, got {time_s!r}")
        with self._lock:
            end = self.world.move_arm(float(height), float(time_s))
            now = self._settle(end - self.settle_s, timeout_s=SETTLE_TIMEOUT_S + ARM_WALL_PER_SIM_S * time_s)
        pads = {f: round(float(self.world.contact_normal_force(f)), 4) for f in PADS}
        return {"arm_position": round(self.world.arm_position(), 6),
                "object_position": [round(float(v), 6) for v in self.world.object_position()],
                "contact_forces": pads, "sim_time": round(now, 6)}

    def _set(self, node, wrench: list[float] | None) -> dict:
        site = self._sites.get(node)
        if site is None:
            raise ControlError(f"no F/T node {node!r} in the rig (F/T nodes: {', '.join(self._sites) or 'none'})")
        with self._lock:
            load = self._loads.get(node)
            if load is None:
                load = self._loads[node] = FtTestLoad(self.world, site)
            before = self.world.time
            if wrench is None:
                load.clear()
            else:
                load.apply(wrench)
            now = self._settle(before)
        return {"node": node, "wrench": [float(v) for v in load.wrench], "sim_time": round(now, 6)}

    def _settle(self, since: float, timeout_s: float = SETTLE_TIMEOUT_S) -> float:
        deadline = time.monotonic() + timeout_s
        while (now := self.world.time) < since + self.settle_s:
            if time.monotonic() > deadline:
                raise ControlError(f"the emulator's world did not reach sim time {since + self.settle_s:g} s within "
                                   f"{timeout_s:g} s of wall time (is its clock running?)")
            time.sleep(0.001)
        return now


def _vector(value, name: str) -> list[float]:
    if (not isinstance(value, list) or len(value) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
        raise ControlError(f"{name} must be 3 finite numbers (m, the world frame), got {value!r}")
    if name == "normal" and not any(value):
        raise ControlError("normal must not be zero")
    return [float(v) for v in value]


def _wrench(value) -> list[float]:
    if (not isinstance(value, list) or len(value) != 6
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
        raise ControlError(f"wrench must be 6 finite numbers (Fx Fy Fz N, Mx My Mz N*m, sensor frame), got {value!r}")
    return [float(v) for v in value]
