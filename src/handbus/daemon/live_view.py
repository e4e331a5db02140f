"""The daemon's Foxglove live view (``hand-daemon --foxglove [PORT]``): the channels of an
MCAP recording (handbus/recording/mcap_schemas.py), served over the Foxglove WebSocket
protocol by the foxglove-sdk server.

Read-only and loopback by default: the server binds 127.0.0.1 unless ``--foxglove-host``
says otherwise and advertises no capability (no client publishing, no services, no
parameters), so a viewer can subscribe and nothing else: commands stay on the MQTT API
with its accounts (docs/security.md).

The control loop is never made to wait for it:

- on the loop, ``offer(device, message)`` (the telemetry the sampler emits anyway) keeps a
  message only if ``1 / rate_hz`` of rig time passed since that device's last one (one
  dict look-up and a compare) and appends it to a bounded deque (full: dropped, counted);
  the frame tap appends a frame only while the frame budget of the current slot lasts and
  only while a viewer is subscribed to /can/frames;
- a publisher thread, ``rate_hz`` times a second, takes the queue, reads the tactile
  arrays' latest images and the grasp controller's force (plain attribute reads), encodes
  JSON and hands it to the SDK, whose own threads do the sockets. A channel nobody
  subscribes to is not encoded at all.

Tactile images here are the driver's baseline-subtracted pressure divided by the array's
LSB (codes), where a recording's are the wire's codes (mcap_schemas).
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass

from handbus.recording import mcap_schemas as ms
from handbus.realtime import as_ordinary_thread

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
DEFAULT_RATE_HZ = 20.0
DEFAULT_FRAMES_PER_S = 200
QUEUE_LIMIT = 4096

_KIND_TOPICS = {"ft_board": (("wrench", "handbus.Wrench"),),
                "servo_amp": (("motor", "handbus.MotorState"), ("joint_states", "foxglove.JointStates")),
                "ball_screw_table": (("motor", "handbus.MotorState"), ("joint_states", "foxglove.JointStates")),
                "tactile_array": (("tactile", "handbus.TactileContact"), ("image", "foxglove.RawImage"))}


@dataclass(frozen=True)
class LiveViewOptions:
    port: int = DEFAULT_PORT
    host: str = DEFAULT_HOST
    rate_hz: float = DEFAULT_RATE_HZ            # per channel, at most
    frames_per_s: int = DEFAULT_FRAMES_PER_S    # raw frames forwarded to /can/frames, at most


def expected_topics(spec) -> dict[str, str]:
    """topic -> schema name of every channel the live view advertises for a rig."""
    topics = {ms.CAN_TOPIC: "handbus.CanFrame", ms.GRASP_TOPIC: "handbus.GraspForce",
              "/bus/telemetry": "handbus.Telemetry", "/loop/telemetry": "handbus.Telemetry"}
    for node in spec.nodes:
        for suffix, schema in _KIND_TOPICS.get(node.kind, ()):
            topics[f"/{node.name}/{suffix}"] = schema
    return topics


class LiveView:
    def __init__(self, daemon, options: LiveViewOptions):
        import foxglove      # the "live" extra; imported only when --foxglove is given

        self._fx = foxglove
        self.options = options
        self._daemon = daemon
        self._min_dt = 1.0 / options.rate_hz
        self._last_t: dict[str, float] = {}
        self._queue: collections.deque = collections.deque()
        self._frames: collections.deque = collections.deque()
        self._frame_budget = 0
        self._want_frames = False
        self.dropped = 0
        self.published = collections.Counter()
        self._context = foxglove.Context()
        self._server = None
        self._channels: dict[str, object] = {}
        self._untaps: list = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_images: dict[str, object] = {}
        self.publisher_cpu_s = 0.0          # CPU time of the publisher thread (encoding + handing over)
        self._started = time.monotonic()

    @property
    def port(self) -> int | None:
        return self._server.port if self._server is not None else None

    # -- setup --------------------------------------------------------------------------
    def start(self) -> None:
        fx = self._fx
        try:
            self._server = fx.start_server(name=f"hand-daemon {self._daemon.rig_id}", host=self.options.host,
                                           port=self.options.port, capabilities=[], context=self._context)
        except RuntimeError as exc:
            raise RuntimeError(f"--foxglove {self.options.port}: cannot serve the live view on "
                               f"{self.options.host}:{self.options.port} ({exc}); give another port "
                               f"(--foxglove PORT, 0: any free one)") from None
        for topic, schema in expected_topics(self._daemon.spec).items():
            self._channel(topic, schema)
        pump = self._daemon.rig.pump
        self._untaps.append(pump.subscribe_all(self._on_frame))
        if hasattr(pump, "subscribe_sent"):
            self._untaps.append(pump.subscribe_sent(self._on_sent))
        self._thread = threading.Thread(target=self._publisher, name="foxglove-live-view", daemon=True)
        self._thread.start()
        log.warning("Foxglove live view (read-only) on ws://%s:%d", self.options.host, self.port)

    def _channel(self, topic: str, schema: str):
        channel = self._channels.get(topic)
        if channel is None:
            fx = self._fx
            channel = self._channels[topic] = fx.Channel(
                topic, schema=fx.Schema(name=schema, encoding="jsonschema", data=ms.schema_bytes(schema)),
                message_encoding="json", context=self._context)
        return channel

    def close(self) -> None:
        for untap in self._untaps:
            untap()
        self._untaps = []
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self._server is not None:
            self._server.stop()
            self._server = None
        lived = max(1e-9, time.monotonic() - self._started)
        log.warning("Foxglove live view closed: %d messages published, %d dropped on the loop side, "
                    "publisher thread CPU %.3f s in %.1f s (%.2f ms/s)", sum(self.published.values()), self.dropped,
                    self.publisher_cpu_s, lived, 1e3 * self.publisher_cpu_s / lived)

    # -- loop side: cheap, never blocks ---------------------------------------------------
    def offer(self, device: str, message: dict) -> None:
        t = message.get("t", 0.0)
        last = self._last_t.get(device)
        if last is not None and t - last < self._min_dt:
            return
        self._last_t[device] = t
        if len(self._queue) >= QUEUE_LIMIT:
            self.dropped += 1
            return
        self._queue.append((device, message, time.time_ns()))

    def _on_frame(self, msg) -> None:
        if self._want_frames and self._frame_budget > 0:
            self._frame_budget -= 1
            self._frames.append(msg)

    def _on_sent(self, msg) -> None:
        if self._want_frames and self._frame_budget > 0:
            import can
            self._frame_budget -= 1
            self._frames.append(can.Message(timestamp=time.time(), arbitration_id=msg.arbitration_id,
                                            is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                                            dlc=msg.dlc, data=msg.data, is_rx=False, check=False))

    # -- publisher thread ----------------------------------------------------------------
    def _publisher(self) -> None:
        as_ordinary_thread()      # started by the control thread: not its priority or core
        period = self._min_dt
        next_at = time.monotonic()
        self._started = time.monotonic()
        while not self._stop.is_set():
            cpu0 = time.thread_time()
            try:
                self._publish_once()
            except Exception:  # noqa: BLE001 - a viewer's trouble must not end the daemon
                log.exception("live view: publishing failed")
            self.publisher_cpu_s += time.thread_time() - cpu0
            next_at += period
            delay = next_at - time.monotonic()
            if delay < 0:
                next_at, delay = time.monotonic(), 0.0
            self._stop.wait(delay)

    def _log(self, message: ms.Message, log_ns: int) -> None:
        channel = self._channel(message.topic, message.schema)
        if channel.has_sinks():
            channel.log(ms.encode(message), log_time=log_ns)
            self.published[message.topic] += 1

    def _publish_once(self) -> None:
        frames_channel = self._channels[ms.CAN_TOPIC]
        self._want_frames = frames_channel.has_sinks()
        self._frame_budget = max(1, int(self.options.frames_per_s * self._min_dt))
        while self._frames:
            msg = self._frames.popleft()
            log_ns = int(msg.timestamp * 1e9) if msg.timestamp else time.time_ns()
            self._log(ms.can_frame(msg, log_ns), log_ns)
        queue = self._queue
        while queue:
            device, message, log_ns = queue.popleft()
            values = {k: v for k, v in message.items() if k not in ("seq", "t")}
            for out in ms.telemetry_messages(device, message.get("seq", 0), message.get("t", 0.0), values, log_ns):
                self._log(out, log_ns)
        now = time.time_ns()
        self._publish_images(now)
        from handbus.daemon.grasp_probe import grasp_messages
        for out in grasp_messages(self._daemon, now):
            self._log(out, now)

    def _publish_images(self, now: int) -> None:
        import numpy as np

        rig = self._daemon.rig
        for node in self._daemon.spec.nodes:
            if node.kind != "tactile_array":
                continue
            topic = f"/{node.name}/image"
            if not self._channels[topic].has_sinks():
                continue
            array = rig.drivers.get(node.name)
            image = getattr(array, "latest", None)
            if image is None or self._last_images.get(node.name) is image:
                continue            # no new image since the last slot
            self._last_images[node.name] = image
            lsb = float(getattr(array, "pressure_lsb_pa", 0.0)) or 1.0
            codes = np.clip(np.rint(np.asarray(image.pressure, dtype=float) / lsb), 0, 255)
            self._log(ms.tactile_image(node.name, codes, now), now)
