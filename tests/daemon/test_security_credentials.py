"""The local operator credential (handbus.daemon.credentials) and how handctl uses it, the
reply-topic rule of the MQTT link, and record_start's directory check, without a daemon."""

from __future__ import annotations

import json
import os
import pwd
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from handbus.cli_common import BadInput
from handbus.daemon import credentials as cr
from handbus.daemon.api import topics
from handbus.daemon.commands import CommandError
from handbus.daemon.embedded_setup import start_embedded_broker
from handbus.daemon.recording_paths import recording_dir
from handbus.handctl.tools.daemon_client import DaemonClient, DaemonUnavailable, with_local_credential, parse_mqtt_url


@pytest.fixture
def state(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    return tmp_path / "state" / "handbus" / "operator.json"


def test_made_once_private_and_kept(state):
    first, done = cr.ensure_credential()
    assert done == "created" and first.path == state
    assert stat.S_IMODE(state.stat().st_mode) == 0o600 and stat.S_IMODE(state.parent.stat().st_mode) == 0o700
    again, done = cr.ensure_credential()
    assert done == "kept" and again.password == first.password
    assert cr.load_credential() == again
    assert [p.name for p in state.parent.iterdir()] == ["operator.json"]       # no temporary left behind


def test_a_file_others_may_read_is_replaced_and_refused_by_clients(state):
    old, _ = cr.ensure_credential()
    state.chmod(0o644)
    with pytest.raises(cr.CredentialError, match=r"mode 0644, must be 0600.*rm "):
        cr.load_credential()
    new, done = cr.ensure_credential()
    assert done.startswith("replaced") and new.password != old.password      # the old one may have leaked
    assert stat.S_IMODE(state.stat().st_mode) == 0o600


def test_a_symlink_is_never_followed(state, tmp_path):
    target = tmp_path / "elsewhere.json"
    target.write_text(json.dumps({"username": "operator", "password": "x" * 40}))
    target.chmod(0o600)
    state.parent.mkdir(parents=True)
    state.symlink_to(target)
    with pytest.raises(cr.CredentialError, match="symlink"):
        cr.load_credential()
    _, done = cr.ensure_credential()
    assert done.startswith("replaced") and not state.is_symlink()
    assert json.loads(target.read_text())["password"] == "x" * 40                # the link's target untouched


def test_garbage_is_replaced(state):
    state.parent.mkdir(parents=True)
    state.write_text("not json")
    state.chmod(0o600)
    with pytest.raises(cr.CredentialError, match="not a credential file"):
        cr.load_credential()
    assert cr.ensure_credential()[1].startswith("replaced")


def test_handctl_uses_it_only_for_a_local_broker_without_a_user(state):
    made, _ = cr.ensure_credential()
    address, used = with_local_credential(parse_mqtt_url("mqtt://127.0.0.1:1"))
    assert (address.username, address.password, used) == (made.username, made.password, state)
    for url in ("mqtt://broker.example:1883", "mqtt://10.1.2.3:1883", "mqtt://someone:pw@127.0.0.1:1883"):
        address, used = with_local_credential(parse_mqtt_url(url))
        assert used is None and address.password != made.password, url


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to listen as another user")
def test_handctl_does_not_send_it_to_a_port_another_user_listens_on(state):
    """Any local user may listen on 127.0.0.1:1883 while hand-daemon is down."""
    cr.ensure_credential()
    other = pwd.getpwnam("nobody").pw_uid
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    squatter = subprocess.Popen(
        [sys.executable, "-c", f"import os,socket,time; os.setuid({other}); s=socket.socket(); "
                               f"s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1); "
                               f"s.bind(('127.0.0.1', {port})); s.listen(); print('up', flush=True); time.sleep(30)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert squatter.stdout.readline().strip() == "up"
        assert cr.listener_owner_problem(port) is not None
        with pytest.raises(BadInput, match=f"held by uid {other}"):
            DaemonClient(f"mqtt://127.0.0.1:{port}", rig="r1")
    finally:
        squatter.kill()
        squatter.wait()
    with socket.socket() as mine:                      # this user's own listener is fine
        mine.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        mine.bind(("127.0.0.1", port))
        mine.listen()
        assert cr.listener_owner_problem(port) is None


async def test_a_refused_login_says_which_credential_and_what_to_do(state):
    broker, _ = await start_embedded_broker(0)
    try:
        with pytest.raises(DaemonUnavailable, match=r"refused the login.*--mqtt mqtt://USER:PASS@"):
            async with DaemonClient(f"mqtt://operator:wrong@127.0.0.1:{broker.port}", rig="r1", timeout_s=2):
                pass
    finally:
        await broker.stop()


def test_the_daemon_replies_only_under_its_reply_subtree():
    assert topics.is_reply_topic("r1", "handbus/v1/r1/reply/operator/handctl-1")
    for topic in ("handbus/v1/r1/status", "handbus/v1/r1/cmd/arm", "handbus/v1/r2/reply/operator/c",
                  "handbus/v1/r1/reply/", "handbus/v1/r1/reply/+/x", "handbus/v1/r1/telemetry/gripper"):
        assert not topics.is_reply_topic("r1", topic), topic
    with pytest.raises(ValueError):
        topics.reply("r1", "a/b", "c")


@pytest.mark.parametrize("name", ["..", "../x", "a/../../x", "/etc", "~root", "a\\b", "a\0b", ""])
def test_recording_dir_refuses_what_leaves_the_root(tmp_path, name):
    with pytest.raises(CommandError) as err:
        recording_dir(tmp_path / "rec", name, "default")
    assert err.value.code == "forbidden_path"


def test_recording_dir_default_and_nested(tmp_path):
    assert recording_dir(tmp_path / "rec", None, "r1-2026") == (tmp_path / "rec" / "r1-2026").resolve()
    assert recording_dir(tmp_path / "rec", "a/b", "x").is_dir()
    (tmp_path / "rec" / "inside").symlink_to(tmp_path / "rec" / "a")             # a link that stays inside: fine
    assert recording_dir(tmp_path / "rec", "inside/c", "x").is_dir()
