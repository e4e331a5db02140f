"""Exactly one reply per request, whatever the payload (issue 12, item 2), as properties:
hypothesis throws random JSON, random bytes, huge numbers, deep nesting and oversize
payloads at every command of a real hand-daemon --sim behind Mosquitto. Each request gets
exactly one reply with a documented code; the daemon stays ready (a valid arm or estop is
undone at once: disarm, reset); nothing moves: the rig is never armed when a motion
command arrives, and no drive's telemetry ever shows its power stage on.

HANDBUS_PROPERTY_EXAMPLES (default 20) sets the random examples per command, on top of the
fixed ones (@example) that give every command each kind of hostile payload every run."""

from __future__ import annotations

import json
import os
import time

import pytest
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st

from daemon_fixtures import broker, running_daemon  # noqa: F401 (fixtures)
from daemon_fixtures import status_of
from handbus.daemon.api import schema
from handbus.daemon.api.payload import MAX_PAYLOAD_BYTES
from handbus.daemon.api.topics import COMMANDS
from sync_api import SyncApi

RIG = "tprop"
# Random payloads per command on top of the fixed ones (each a round trip through the live
# daemon: the whole file took 30 s with 20 on this machine); HANDBUS_PROPERTY_EXAMPLES=200
# for a long hunt.
EXAMPLES = int(os.environ.get("HANDBUS_PROPERTY_EXAMPLES", "20"))
DRIVES = ("gripper", "table")

# -- payloads -------------------------------------------------------------------------------
_scalars = (st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True)
            | st.text(max_size=40))
_json = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=12),
                                                                                              inner, max_size=5),
                     max_leaves=15)


def _params_of(command: str) -> st.SearchStrategy[dict]:
    """Objects keyed by the command's own parameter names (and a few others): values of any
    JSON type, so the schema and the handlers see near-misses, not only nonsense."""
    names = list(schema.COMMAND_PARAMS[command].get("properties", {})) + ["force", "device", "x"]
    return st.dictionaries(st.sampled_from(names), _json, max_size=4)


def _dumps(value) -> bytes:
    return json.dumps(value, allow_nan=True).encode()


_huge = st.one_of(
    st.integers(21, 6000).map(lambda n: b'{"device": ' + b"9" * n + b"}"),
    st.sampled_from([b'{"force": 1e400}', b'{"force": -1e999}', b'{"velocity": NaN}', b'{"samples": Infinity}',
                     b'{"force": 1' + b"0" * 400 + b"}", b'{"force": 10E+999999999}']),
)
_deep = st.integers(17, 60_000).flatmap(lambda n: st.sampled_from([b"[" * n + b"]" * n, b'{"a":' * n + b"1" + b"}" * n,
                                                                    b"[" * n]))
_oversize = st.integers(MAX_PAYLOAD_BYTES + 1, 300_000).map(lambda n: b'{"reason": "' + b"x" * n + b'"}')


def payloads(command: str) -> st.SearchStrategy[bytes]:
    return st.one_of(_json.map(_dumps), _params_of(command).map(_dumps), st.binary(max_size=300), _huge, _deep,
                     _oversize)


#: Thrown at every command. The motion and stop commands also get FIXED_MORE.
FIXED = [b"STOP!", b"", b"   ", b"null", b"[1, 2]", b"3", b"[" * 100_000, b"9" * 5000,
         b'{"x": ' + b"9" * 5000 + b"}", b'{"x": 1e400}']
FIXED_MORE = [b'"text"', b'{"a": 1, "a": 2}', b"\xff\xfe", b'{"s": "\\ud800"}',
              b"x" * (MAX_PAYLOAD_BYTES + 1), b'{"reason": "' + b"y" * 300 + b'"}']
MOTION = {"estop", "arm", "jog", "enable", "grasp", "release"}


# -- the daemon ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def api(broker, tmp_path_factory):
    work = tmp_path_factory.mktemp("props")
    # Its cwd is a scratch directory: a random valid record_start {"dir": ...} writes there.
    with running_daemon(broker, RIG, work, cwd=work) as d:
        client = SyncApi(broker, RIG)
        client.wait(lambda: client.telemetry.get("gripper") and client.telemetry.get("table"), "drive telemetry")
        start = {drive: client.telemetry[drive][-1]["position"] for drive in DRIVES}
        yield client
        try:
            time.sleep(1.0)                  # a second reply to anything would have landed by now
            twice = {corr: got for corr, got in client.replies.items() if len(got) != 1}
            assert not twice, f"requests answered more than once: {list(twice.values())[:3]}"
            for drive in DRIVES:
                states = {m["state"] for m in client.telemetry[drive]}
                assert "OPERATION_ENABLED" not in states, (drive, states)
                assert abs(client.telemetry[drive][-1]["position"] - start[drive]) < 1e-3, drive
            assert d.proc.poll() is None, d.log()
        finally:
            client.close()


def _undo(api: SyncApi, command: str, reply: dict) -> None:
    """Back to ready after a valid command that leaves it (each undo checked itself)."""
    if not reply["ok"]:
        return
    if command == "arm":
        api.ok("disarm")
    elif command == "estop":
        api.ok("reset")
    elif command == "record_start":
        api.ok("record_stop")


def check_one(api: SyncApi, command: str, payload: bytes) -> None:
    reply = api.request(command, payload)
    assert set(reply) in ({"ok", "result"}, {"ok", "error"}), reply
    if not reply["ok"]:
        assert reply["error"]["code"] in schema.ERROR_CODES and reply["error"]["message"], reply
        assert len(reply["error"]["message"]) <= 1000, reply           # a message quotes, never echoes a payload
    elif command == "estop":
        assert reply["result"]["state"] == "estop", reply
    _undo(api, command, reply)
    state = api.ok("info")["state"]
    assert state == "ready", (command, payload[:80], reply, state)


@pytest.mark.parametrize("command", list(COMMANDS) + ["no_such_command"])
def test_every_payload_at_every_command_gets_one_reply_and_nothing_moves(broker, api, command):
    strategy = payloads(command if command in COMMANDS else "info")

    # No shrinking: every example is a round trip through the live daemon (and a failure can
    # leave it out of ready, so each shrink step would fail again for the same reason): the
    # first failing payload is reported as it was.
    @settings(max_examples=EXAMPLES, deadline=None, database=None, phases=[Phase.explicit, Phase.generate],
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example])
    @given(payload=strategy)
    def prop(payload: bytes) -> None:
        check_one(api, command, payload)

    for fixed in FIXED + (FIXED_MORE if command in MOTION else []):
        prop = example(payload=fixed)(prop)
    prop()
    assert status_of(broker, RIG)["state"] == "ready"
