"""docs/security.md's table, row by row: who may do what on each broker set-up.

Set-ups: the embedded broker as hand-daemon starts it (embedded_setup.start_embedded_broker)
by default, with --broker-acl-file (the shipped config/mosquitto/acl), with
--broker-password-file, with both, and a real Mosquitto with the shipped ACL. Every check is
done through the broker with real MQTT clients: a publish counts as allowed only if a client
entitled to read the topic receives it, a read only if the message arrives.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
import uuid
from dataclasses import dataclass
from pathlib import Path

import aiomqtt
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from broker_fixtures import make_password_file  # noqa: E402
from mosquitto import ACL, PASSWORDS, Mosquitto, mosquitto_binary  # noqa: E402

from handbus.daemon import credentials as cr  # noqa: E402
from handbus.daemon.embedded_setup import start_embedded_broker  # noqa: E402

RIG = "r1"
ROOT = f"handbus/v1/{RIG}"
NEGATIVE_WAIT_S = 1.0       # how long a message that must not arrive is waited for


@dataclass(frozen=True)
class Login:
    user: str | None
    password: str | None
    client_id: str

    def client(self, port: int) -> aiomqtt.Client:
        return aiomqtt.Client("127.0.0.1", port, username=self.user, password=self.password,
                              identifier=self.client_id, protocol=aiomqtt.ProtocolVersion.V5, timeout=5)


@dataclass
class Setup:
    port: int
    logins: dict[str, Login]     # role -> login: daemon, operator, viewer (absent: no such role)


def fresh(login: Login) -> Login:
    """The same account under a new client id (a second client of it)."""
    return Login(login.user, login.password, f"{login.user or 'anon'}-{uuid.uuid4().hex[:8]}")


def _login(user, password) -> Login:
    return Login(user, password, f"{user or 'anon'}-{uuid.uuid4().hex[:8]}")


# -- the set-ups ---------------------------------------------------------------------------
@contextlib.asynccontextmanager
async def embedded(tmp_path: Path, monkeypatch, mode: str):
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    password_file = acl_file = None
    if mode in ("passwords", "passwords+acl"):
        password_file = make_password_file(tmp_path / "passwd",
                                           {"operator": "op-secret", "viewer": "view-secret"})
    if mode in ("passwords+acl", "acl"):
        acl_file = ACL
    broker, url = await start_embedded_broker(0, password_file, acl_file)
    try:
        logins = {"daemon": _login(url.username, url.password)}
        if mode in ("default", "acl"):
            operator = cr.load_credential()
            logins["operator"] = _login(operator.username, operator.password)
            logins["viewer"] = _login(None, None)            # anonymous: watch only
        else:
            logins["operator"] = _login("operator", "op-secret")
            logins["viewer"] = _login("viewer", "view-secret")
        yield Setup(broker.port, logins)
    finally:
        await broker.stop()


@pytest.fixture(scope="module")
def mosquitto_broker(tmp_path_factory):
    if mosquitto_binary() is None:
        pytest.skip("mosquitto is not installed")
    m = Mosquitto(tmp_path_factory.mktemp("mosq-rights")).start()
    yield m
    m.stop()


@contextlib.asynccontextmanager
async def shipped_mosquitto(m: Mosquitto):
    yield Setup(m.port, {role: _login(role, PASSWORDS[role]) for role in ("daemon", "operator", "viewer")})


# -- the probes ----------------------------------------------------------------------------
async def _received(client: aiomqtt.Client, payload: bytes, timeout: float) -> bool:
    with contextlib.suppress(TimeoutError):
        async with asyncio.timeout(timeout):
            async for message in client.messages:
                if message.payload == payload:
                    return True
    return False


async def publish_arrives(s: Setup, who: Login, topic: str, reader: Login, retain: bool = False) -> bool:
    """Does ``who``'s publish on ``topic`` reach ``reader`` (a client entitled to read it)?"""
    payload = json.dumps({"probe": uuid.uuid4().hex}).encode()
    async with reader.client(s.port) as r:      # reader: a client of its own, never who's id
        await r.subscribe(topic, qos=1)
        try:
            async with who.client(s.port) as w:
                with contextlib.suppress(aiomqtt.MqttCodeError):      # a refused QoS 1 publish (v5 PUBACK 0x87)
                    await w.publish(topic, payload, qos=1, retain=retain)
        except aiomqtt.MqttError:
            return False                                             # not even let in
        return await _received(r, payload, NEGATIVE_WAIT_S)


async def can_read(s: Setup, who: Login, topic_filter: str, topic: str, writer: Login) -> bool:
    """Does ``who``, subscribed to ``topic_filter``, get what ``writer`` publishes on ``topic``?"""
    payload = json.dumps({"probe": uuid.uuid4().hex}).encode()
    try:
        async with who.client(s.port) as r:
            with contextlib.suppress(aiomqtt.MqttCodeError):
                await r.subscribe(topic_filter, qos=1)
            async with writer.client(s.port) as w:
                await w.publish(topic, payload, qos=1)
            return await _received(r, payload, NEGATIVE_WAIT_S)
    except aiomqtt.MqttError:
        return False


def reply_of(login: Login) -> str:
    return f"{ROOT}/reply/{login.user or 'anonymous'}/{login.client_id}"


# action -> (check, description); each check returns True if the broker let it happen
async def _command(s, who):
    return await publish_arrives(s, s.logins[who], f"{ROOT}/cmd/arm", fresh(s.logins["daemon"]))


async def _forge_status(s, who):
    return await publish_arrives(s, s.logins[who], f"{ROOT}/status", fresh(s.logins["operator"]), retain=True)


async def _forge_telemetry(s, who):
    return await publish_arrives(s, s.logins[who], f"{ROOT}/telemetry/gripper", fresh(s.logins["operator"]))


async def _forge_event(s, who):
    return await publish_arrives(s, s.logins[who], f"{ROOT}/events/fault", fresh(s.logins["operator"]))


async def _forge_reply(s, who):
    """A reply into another operator client's reply topic (it would take it for the daemon's)."""
    victim = fresh(s.logins["operator"])
    return await publish_arrives(s, s.logins[who], reply_of(victim), victim)


async def _watch(s, who):
    results = [await can_read(s, s.logins[who], f"{ROOT}/{t}", f"{ROOT}/{t}", fresh(s.logins["daemon"]))
               for t in ("status", "telemetry/gripper", "events/fault")]
    assert len(set(results)) == 1, f"status/telemetry/events differ for {who}: {results}"
    return results[0]


async def _read_own_reply(s, who):
    me = s.logins[who]
    return await can_read(s, me, reply_of(me), reply_of(me), fresh(s.logins["daemon"]))


async def _read_others_reply(s, who):
    """Another client's reply: same user, other client id, or every reply by wildcard."""
    me, victim = s.logins[who], fresh(s.logins["operator"])
    wildcard = await can_read(s, me, f"{ROOT}/reply/#", reply_of(victim), fresh(s.logins["daemon"]))
    direct = await can_read(s, me, reply_of(victim), reply_of(victim), fresh(s.logins["daemon"]))
    return wildcard or direct


async def _read_commands(s, who):
    return await can_read(s, s.logins[who], f"{ROOT}/cmd/#", f"{ROOT}/cmd/arm", fresh(s.logins["operator"]))


ACTIONS = {"command": _command, "forge status": _forge_status, "forge telemetry": _forge_telemetry,
           "forge event": _forge_event, "forge reply": _forge_reply, "watch": _watch,
           "read own reply": _read_own_reply, "read another's reply": _read_others_reply,
           "read commands": _read_commands}

# The table of docs/security.md: set-up -> role -> the actions it may do (all others: refused).
MAY = {
    "embedded default": {
        "daemon": {"forge status", "forge telemetry", "forge event", "forge reply", "read commands"},
        "operator": {"command", "watch", "read own reply"},
        "viewer": {"watch"},                                         # anonymous
    },
    "embedded --broker-acl-file": {          # the shipped ACL; no password file: the local credential
        "daemon": {"forge status", "forge telemetry", "forge event", "forge reply", "read commands"},
        "operator": {"command", "watch", "read own reply"},
        "viewer": set(),                                             # anonymous: the ACL has nothing for it
    },
    "embedded --broker-password-file": {
        "daemon": {"forge status", "forge telemetry", "forge event", "forge reply", "read commands"},
        "operator": {"command", "watch", "read own reply"},
        "viewer": {"command", "watch", "read own reply"},            # every account of the file commands
    },
    "embedded --broker-password-file --broker-acl-file": {
        "daemon": {"forge status", "forge telemetry", "forge event", "forge reply", "read commands"},
        "operator": {"command", "watch", "read own reply"},
        "viewer": {"watch", "read own reply"},
    },
    "mosquitto shipped config": {
        # the reply pattern applies to every account, the daemon's too (it never asks for replies)
        "daemon": {"forge status", "forge telemetry", "forge event", "forge reply", "read commands",
                   "read own reply"},
        "operator": {"command", "watch", "read own reply"},
        "viewer": {"watch", "read own reply"},
    },
}
ROWS = [(setup, role, action, action in MAY[setup][role])
        for setup in MAY for role in ("daemon", "operator", "viewer") for action in ACTIONS]

_EMBEDDED_MODE = {"embedded default": "default", "embedded --broker-acl-file": "acl", "embedded --broker-password-file": "passwords",
                  "embedded --broker-password-file --broker-acl-file": "passwords+acl"}


@pytest.mark.parametrize("setup,role,action,allowed", ROWS,
                         ids=[f"{s}|{r}|{a}" for s, r, a, _ in ROWS])
async def test_who_may_do_what(setup, role, action, allowed, tmp_path, monkeypatch, request):
    if setup in _EMBEDDED_MODE:
        context = embedded(tmp_path, monkeypatch, _EMBEDDED_MODE[setup])
    else:
        context = shipped_mosquitto(request.getfixturevalue("mosquitto_broker"))
    async with context as s:
        done = await ACTIONS[action](s, role)
    assert done is allowed, f"{setup}: {role} {'may' if allowed else 'must not'} {action}"


# -- identities ----------------------------------------------------------------------------
async def test_embedded_broker_refuses_a_session_takeover_by_another_user(tmp_path, monkeypatch):
    """The daemon's session cannot be taken (and the daemon disconnected) by a client that
    names its client id without its credentials; the daemon's own reconnect still can."""
    async with embedded(tmp_path, monkeypatch, "default") as s:
        daemon = s.logins["daemon"]
        async with daemon.client(s.port) as d:
            await d.subscribe(f"{ROOT}/cmd/#", qos=1)
            for intruder in (Login(None, None, daemon.client_id),
                             Login(s.logins["operator"].user, s.logins["operator"].password, daemon.client_id)):
                with pytest.raises(aiomqtt.MqttError):
                    async with intruder.client(s.port):
                        pass
            # still connected and served: an operator's command reaches it
            async with s.logins["operator"].client(s.port) as o:
                await o.publish(f"{ROOT}/cmd/estop", b"{}", qos=1)
            assert await _received(d, b"{}", 10.0)


async def test_wrong_password_and_unknown_user_are_refused(tmp_path, monkeypatch):
    async with embedded(tmp_path, monkeypatch, "default") as s:
        for user, password in (("operator", "guess"), (cr.DAEMON_USER, "guess"), ("nobody", "x")):
            with pytest.raises(aiomqtt.MqttError):
                async with Login(user, password, "x").client(s.port):
                    pass
