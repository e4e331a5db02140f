"""Fixtures of the daemon tests (imported by test_daemon_*.py, not a conftest, so the broker
tests next to them are untouched): a real Mosquitto (mosquitto.py), hand-daemon as a process
on the emulated rig, and two kinds of client: the Mosquitto command-line tools (independent
of this project's code) and aiomqtt."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import aiomqtt
import pytest
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

sys.path.insert(0, str(Path(__file__).parent))
from mosquitto import ROOT, Mosquitto, mosquitto_binary  # noqa: E402

REFERENCE_RIG = ROOT / "rigs" / "reference.toml"
BOOT_TIMEOUT_S = 90.0

if mosquitto_binary() is None or shutil.which("mosquitto_pub") is None:
    # scripts/test-all.sh (CI) installs it and sets HANDBUS_REQUIRE_MOSQUITTO: there a missing
    # Mosquitto is a failure, never a quietly skipped test of the real broker.
    if os.environ.get("HANDBUS_REQUIRE_MOSQUITTO"):
        raise RuntimeError("HANDBUS_REQUIRE_MOSQUITTO is set but mosquitto/mosquitto_pub are not installed")
    pytest.skip("mosquitto is not installed (apt-get install mosquitto mosquitto-clients)", allow_module_level=True)


def status_of(broker: Mosquitto, rig: str) -> dict | None:
    """The retained status, read with mosquitto_sub (None if nothing is retained)."""
    out = subprocess.run(["mosquitto_sub", *broker.auth("viewer"), "-t", f"handbus/v1/{rig}/status", "-C", "1",
                          "-W", "2"], capture_output=True, text=True)
    return json.loads(out.stdout) if out.stdout.strip() else None


class DaemonProcess:
    def __init__(self, broker: Mosquitto, rig: str, log_dir: Path, *extra: str, env: dict | None = None,
                 url: str | None = None, cwd: Path | None = None, rig_path: Path = REFERENCE_RIG):
        self.broker, self.rig = broker, rig
        self.log_path = log_dir / f"hand-daemon-{rig}-{uuid.uuid4().hex[:6]}.log"
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "handbus.daemon.main", "--rig", str(rig_path), "--sim",
             "--mqtt", url or broker.url("daemon"), "--rig-id", rig, "--max-backoff", "1", "-v", *extra],
            stdout=self._log, stderr=subprocess.STDOUT, cwd=cwd,
            env={**os.environ, "HANDBUS_LOCK_DIR": str(log_dir / "locks"), **(env or {})})

    def wait_ready(self) -> dict:
        deadline = time.monotonic() + BOOT_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"hand-daemon exited with {self.proc.returncode}:\n{self.log()}")
            status = status_of(self.broker, self.rig)
            if status and status.get("state") == "ready" and status.get("pid") == self.proc.pid:
                return status
            time.sleep(0.3)
        raise AssertionError(f"hand-daemon not ready within {BOOT_TIMEOUT_S:g} s:\n{self.log()}")

    def wait_armed_status(self, timeout_s: float = 60.0) -> dict:
        """The retained status once it says armed (after a broker restart: republished)."""
        deadline = time.monotonic() + timeout_s
        status = None
        while time.monotonic() < deadline:
            status = status_of(self.broker, self.rig)
            if status and status.get("state") == "armed":
                return status
            time.sleep(0.3)
        raise AssertionError(f"status not armed within {timeout_s:g} s (last: {status}):\n{self.log()}")

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")[-5000:]

    def terminate(self, timeout_s: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
                raise AssertionError(f"hand-daemon did not stop on SIGTERM within {timeout_s:g} s:\n{self.log()}")
        self._log.close()
        return self.proc.returncode


def cli_request(broker: Mosquitto, account: str, rig: str, command: str, payload: str = "{}",
                timeout_s: float = 10.0) -> dict | None:
    """One request with mosquitto_pub and its reply read with mosquitto_sub (None: no reply)."""
    # The shipped ACL lets only this user with this client id read reply/<user>/<client id>.
    reader = f"cli-{uuid.uuid4().hex[:8]}"
    reply_topic = f"handbus/v1/{rig}/reply/{account}/{reader}"
    correlation = uuid.uuid4().hex
    sub = subprocess.Popen(["mosquitto_sub", *broker.auth(account), "-i", reader, "-t", reply_topic, "-C", "1",
                            "-W", str(int(timeout_s)), "-F", "%D %p"], stdout=subprocess.PIPE, text=True)
    time.sleep(0.4)   # let the subscription land before the request goes out
    subprocess.run(["mosquitto_pub", *broker.auth(account), "-q", "1", "-t", f"handbus/v1/{rig}/cmd/{command}",
                    "-m", payload, "-D", "publish", "response-topic", reply_topic,
                    "-D", "publish", "correlation-data", correlation], capture_output=True, timeout=10)
    out, _ = sub.communicate(timeout=timeout_s + 5)
    if not out.strip():
        return None
    got_correlation, _, body = out.strip().partition(" ")
    assert got_correlation == correlation, f"correlation data {got_correlation!r} != {correlation!r}"
    return json.loads(body)


class Api:
    """An aiomqtt client of the API: requests, and telemetry/events collected per topic."""

    def __init__(self, broker: Mosquitto, rig: str, account: str = "operator"):
        self.broker, self.rig, self.account = broker, rig, account
        self.client_id = f"test-{uuid.uuid4().hex[:8]}"
        self.reply_topic = f"handbus/v1/{rig}/reply/{account}/{self.client_id}"
        self._pending: dict[bytes, asyncio.Future] = {}
        self.messages: dict[str, list[dict]] = {}
        self._client: aiomqtt.Client | None = None
        self._task: asyncio.Task | None = None

    async def __aenter__(self) -> "Api":
        from mosquitto import PASSWORDS
        self._client = aiomqtt.Client("127.0.0.1", self.broker.port, username=self.account,
                                      password=PASSWORDS[self.account], identifier=self.client_id,
                                      protocol=aiomqtt.ProtocolVersion.V5)
        await self._client.__aenter__()
        await self._client.subscribe(self.reply_topic, qos=1)
        self._task = asyncio.create_task(self._read())
        return self

    async def __aexit__(self, *exc) -> None:
        self._task.cancel()
        await asyncio.gather(self._task, return_exceptions=True)
        await self._client.__aexit__(None, None, None)

    async def subscribe(self, suffix: str) -> None:
        await self._client.subscribe(f"handbus/v1/{self.rig}/{suffix}", qos=0)

    async def _read(self) -> None:
        async for message in self._client.messages:
            topic = str(message.topic)
            body = json.loads(message.payload)
            if topic == self.reply_topic:
                corr = getattr(message.properties, "CorrelationData", None)
                fut = self._pending.pop(corr, None)
                if fut is not None and not fut.done():
                    fut.set_result(body)
            else:
                self.messages.setdefault(topic.removeprefix(f"handbus/v1/{self.rig}/"), []).append(body)

    async def send(self, command: str, payload: bytes, *, retain: bool = False) -> asyncio.Future:
        """Publish a request with any payload, retained or not; the future of its reply."""
        corr = uuid.uuid4().bytes
        fut = asyncio.get_running_loop().create_future()
        self._pending[corr] = fut
        props = Properties(PacketTypes.PUBLISH)
        props.ResponseTopic = self.reply_topic
        props.CorrelationData = corr
        await self._client.publish(f"handbus/v1/{self.rig}/cmd/{command}", payload, qos=1, retain=retain,
                                   properties=props)
        return fut

    async def request(self, command: str, params: dict | None = None, *, raw: bytes | None = None,
                      timeout_s: float = 20.0) -> dict:
        payload = raw if raw is not None else json.dumps(params or {}).encode()
        return await asyncio.wait_for(await self.send(command, payload), timeout_s)

    async def jog_gripper(self, velocity: float = 20.0, hold_s: float = 2.0) -> None:
        """From ready: armed, the gripper enabled and jogging (a ``hold_s`` dead-man, renewed by nobody)."""
        await self.ok("arm")
        await self.ok("enable", {"device": "gripper"})
        await self.ok("jog", {"axis": "gripper", "velocity": velocity, "hold_s": hold_s})

    async def ok(self, command: str, params: dict | None = None, **kw) -> dict:
        reply = await self.request(command, params, **kw)
        assert reply["ok"], f"{command} {params}: {reply}"
        return reply["result"]

    def telemetry(self, device: str) -> list[dict]:
        return self.messages.get(f"telemetry/{device}", [])

    async def wait_for(self, condition, timeout_s: float = 20.0, what: str = "condition"):
        return await wait_until(condition, what, timeout_s)


async def wait_until(condition, what: str = "condition", timeout_s: float = 20.0):
    """The first truthy value of ``condition()``, polled every 50 ms; AssertionError after
    ``timeout_s`` naming ``what`` (only a guard against hangs, never a timing check)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        await asyncio.sleep(0.05)
    raise AssertionError(f"{what} not reached within {timeout_s:g} s")


@pytest.fixture(scope="module")
def broker(tmp_path_factory):
    m = Mosquitto(tmp_path_factory.mktemp("mosquitto")).start()
    yield m
    m.stop()


@contextlib.contextmanager
def running_daemon(broker, rig: str, workdir: Path, *extra: str, **kwargs):
    """A started, ready `hand-daemon --sim` for rig id ``rig``; on leaving, SIGTERM and the
    exit code checked (0: the axes stopped and the recordings flushed)."""
    d = DaemonProcess(broker, rig, workdir, *extra, **kwargs)
    try:
        d.wait_ready()
        yield d
    finally:
        code = d.terminate()
        assert code == 0, f"hand-daemon exit code {code}:\n{d.log()}"


@pytest.fixture(scope="module")
def daemon(broker, tmp_path_factory):
    with running_daemon(broker, "t1", tmp_path_factory.mktemp("daemon")) as d:
        yield d
