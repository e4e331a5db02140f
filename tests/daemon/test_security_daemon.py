"""hand-daemon's identity and defaults, end to end (the daemon as a process on the emulated
rig): the embedded broker is closed by default and handctl still works by itself; the
password/ACL options let the daemon in; its client id is nowhere to be read and naming the
old predictable one takes nothing over; a Response Topic outside reply/ gets no publish;
record_start writes only under the recording directory (docs/security.md)."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from daemon_fixtures import REFERENCE_RIG, DaemonProcess, cli_request, running_daemon  # noqa: E402
from mosquitto import ACL, Mosquitto, free_tcp_port  # noqa: E402

BOOT_TIMEOUT_S = 90.0


class EmbeddedDaemon:
    """hand-daemon with its embedded broker on a free port, its state (the credential) and
    recordings in ``root``."""

    def __init__(self, root: Path, rig: str, *extra: str):
        self.root, self.rig, self.port = root, rig, free_tcp_port()
        self.state = root / "state"
        self.recordings = root / "recordings"
        self.env = {**os.environ, "HANDBUS_LOCK_DIR": str(root / "locks"), "XDG_STATE_HOME": str(self.state)}
        self.env.pop("HANDBUS_MQTT_URL", None)
        self.log_path = root / f"daemon-{rig}.log"
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "handbus.daemon.main", "--rig", str(REFERENCE_RIG), "--sim", "--rig-id", rig,
             "--broker-port", str(self.port), "--recordings-dir", str(self.recordings), "-v", *extra],
            stdout=self._log, stderr=subprocess.STDOUT, env=self.env)

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")[-5000:]

    def sub_args(self, *login: str) -> list[str]:
        return ["-h", "127.0.0.1", "-p", str(self.port), "-V", "mqttv5", *login]

    def status(self, *login: str) -> dict | None:
        out = subprocess.run(["mosquitto_sub", *self.sub_args(*login), "-t", f"handbus/v1/{self.rig}/status",
                              "-C", "1", "-W", "1"], capture_output=True, text=True)
        return json.loads(out.stdout) if out.stdout.strip() else None

    def wait_ready(self, *login: str) -> dict:
        deadline = time.monotonic() + BOOT_TIMEOUT_S
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, f"hand-daemon exited {self.proc.returncode}:\n{self.log()}"
            status = self.status(*login)
            if status and status.get("state") == "ready":
                return status
            time.sleep(0.3)
        raise AssertionError(f"hand-daemon not ready within {BOOT_TIMEOUT_S:g} s:\n{self.log()}")

    def credential(self) -> dict:
        return json.loads((self.state / "handbus" / "operator.json").read_text())

    def request(self, command: str, payload: str = "{}", *login: str, client_id: str | None = None,
                user: str = "anonymous", timeout_s: float = 8.0) -> dict | None:
        """One request as ``login`` (mosquitto_pub/sub), its reply (None: none came)."""
        reader = client_id or f"cli-{uuid.uuid4().hex[:8]}"
        reply_topic = f"handbus/v1/{self.rig}/reply/{user}/{reader}"
        sub = subprocess.Popen(["mosquitto_sub", *self.sub_args(*login), "-i", reader, "-t", reply_topic,
                                "-C", "1", "-W", str(int(timeout_s))], stdout=subprocess.PIPE, text=True)
        time.sleep(0.4)
        subprocess.run(["mosquitto_pub", *self.sub_args(*login), "-q", "1", "-t",
                        f"handbus/v1/{self.rig}/cmd/{command}", "-m", payload, "-D", "publish", "response-topic",
                        reply_topic, "-D", "publish", "correlation-data", "c1"], capture_output=True, timeout=10)
        out, _ = sub.communicate(timeout=timeout_s + 5)
        return json.loads(out) if out.strip() else None

    def operator(self, command: str, payload: str = "{}") -> dict | None:
        c = self.credential()
        return self.request(command, payload, "-u", c["username"], "-P", c["password"], user=c["username"])

    def handctl(self, *argv: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "handbus.handctl.main", *argv], capture_output=True, text=True,
                              timeout=120, env=self.env)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            code = self.proc.wait(30)
            assert code == 0, f"hand-daemon exit code {code}:\n{self.log()}"
        self._log.close()


@pytest.fixture(scope="module")
def default_daemon(tmp_path_factory):
    d = EmbeddedDaemon(tmp_path_factory.mktemp("secure-default"), "s1")
    try:
        d.wait_ready()
        yield d
    finally:
        d.stop()


# -- secure by default ---------------------------------------------------------------------
def test_first_start_makes_a_private_operator_credential(default_daemon):
    path = default_daemon.state / "handbus" / "operator.json"
    st = path.stat()
    assert stat.S_IMODE(st.st_mode) == 0o600 and st.st_uid == os.geteuid()
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    c = default_daemon.credential()
    assert c["username"] == "operator" and len(c["password"]) >= 32


def test_anonymous_clients_may_watch_but_not_command(default_daemon):
    assert default_daemon.status()["state"] == "ready"             # anonymous: status is readable
    assert default_daemon.request("arm") is None                   # dropped by the broker: no reply
    assert default_daemon.status()["state"] == "ready"             # and nothing was armed


def test_handctl_finds_the_local_credential_by_itself(default_daemon):
    """The README's walk-through: no password given anywhere."""
    url = f"mqtt://127.0.0.1:{default_daemon.port}"
    res = default_daemon.handctl("daemon", "status", "--mqtt", url)
    assert res.returncode == 0 and "ready" in res.stdout, res.stdout + res.stderr
    res = default_daemon.handctl("daemon", "arm", "--mqtt", url)
    assert res.returncode == 0, res.stdout + res.stderr
    assert default_daemon.status()["state"] == "armed"
    res = default_daemon.handctl("daemon", "disarm", "--mqtt", url)
    assert res.returncode == 0, res.stdout + res.stderr


def test_the_daemon_client_id_is_published_nowhere(default_daemon):
    status = default_daemon.status()
    info = default_daemon.operator("info")["result"]
    for doc in (status, info):
        assert "hand-daemon-" not in json.dumps(doc)


def test_even_knowing_its_client_id_no_other_account_takes_the_daemons_session(default_daemon):
    """The embedded broker refuses a takeover by another user (0x85). The id is read here from
    the daemon's own log (-v), as if it had leaked."""
    import re
    found = re.findall(r"as '(hand-daemon-[0-9a-f]{32})' \(user 'hand-daemon'", default_daemon.log_path.read_text())
    assert found, default_daemon.log()
    daemon_id = found[-1]
    c = default_daemon.credential()
    for login in ([], ["-u", c["username"], "-P", c["password"]]):
        out = subprocess.run(["mosquitto_sub", *default_daemon.sub_args(*login), "-i", daemon_id,
                              "-t", f"handbus/v1/{default_daemon.rig}/status", "-C", "1", "-W", "3"],
                             capture_output=True, text=True, timeout=20)
        assert out.returncode != 0 and not out.stdout.strip(), (login, out)
    info = default_daemon.operator("info")
    assert info and info["ok"], info
    assert info["result"]["mqtt"]["disconnects"] == 0 and info["result"]["mqtt"]["connects"] == 1


def test_a_response_topic_outside_reply_gets_no_publish(default_daemon):
    """An operator naming the status topic as its Response Topic must not make the daemon
    publish a reply there (a forged status in the daemon's name)."""
    c = default_daemon.credential()
    login = ["-u", c["username"], "-P", c["password"]]
    status_topic = f"handbus/v1/{default_daemon.rig}/status"
    watch = subprocess.Popen(["mosquitto_sub", *default_daemon.sub_args(), "-t", status_topic, "-W", "4"],
                             stdout=subprocess.PIPE, text=True)
    time.sleep(0.5)
    subprocess.run(["mosquitto_pub", *default_daemon.sub_args(*login), "-q", "1", "-t",
                    f"handbus/v1/{default_daemon.rig}/cmd/info", "-m", "{}", "-D", "publish", "response-topic",
                    status_topic], capture_output=True, timeout=10)
    out, _ = watch.communicate(timeout=10)
    seen = [json.loads(line) for line in out.splitlines() if line.strip()]
    assert seen and all("ok" not in m for m in seen), seen       # only real statuses (the retained one)


# -- record_start (item 9) -------------------------------------------------------------------
@pytest.mark.parametrize("where", ["../escape", "/tmp/handbus-escape", "~/escape", "a/../../escape", "a\\b"])
def test_record_start_outside_the_recording_directory_is_refused(default_daemon, where):
    reply = default_daemon.operator("record_start", json.dumps({"dir": where}))
    assert reply["ok"] is False and reply["error"]["code"] == "forbidden_path", reply
    assert str(default_daemon.recordings.resolve()) in reply["error"]["message"]
    assert not Path("/tmp/handbus-escape").exists()
    assert not (default_daemon.root / "escape").exists()


def test_record_start_through_a_symlink_out_is_refused(default_daemon, tmp_path):
    default_daemon.recordings.mkdir(parents=True, exist_ok=True)
    outside = tmp_path / "outside"
    outside.mkdir()
    (default_daemon.recordings / "link").symlink_to(outside)
    reply = default_daemon.operator("record_start", json.dumps({"dir": "link/run"}))
    assert reply["ok"] is False and reply["error"]["code"] == "forbidden_path", reply
    assert list(outside.iterdir()) == []


def test_record_start_under_the_recording_directory_works(default_daemon):
    reply = default_daemon.operator("record_start", json.dumps({"dir": "2026/run1"}))
    assert reply["ok"], reply
    assert Path(reply["result"]["dir"]).resolve() == (default_daemon.recordings / "2026" / "run1").resolve()
    assert default_daemon.operator("record_stop")["ok"]


# -- --broker-password-file / --broker-acl-file ---------------------------------------------------
def test_password_and_acl_files_let_the_daemon_in_and_keep_viewers_out(tmp_path):
    from broker_fixtures import make_password_file
    passwd = make_password_file(tmp_path / "passwd", {"operator": "op-secret", "viewer": "view-secret"})
    d = EmbeddedDaemon(tmp_path, "s2", "--broker-password-file", str(passwd), "--broker-acl-file", str(ACL))
    try:
        viewer = ("-u", "viewer", "-P", "view-secret")
        operator = ("-u", "operator", "-P", "op-secret")
        assert d.wait_ready(*viewer)["state"] == "ready"           # the daemon logged in and published
        assert d.status() is None                                  # anonymous clients are refused
        assert d.request("arm", "{}", *viewer, user="viewer") is None
        reply = d.request("arm", "{}", *operator, user="operator")
        assert reply and reply["ok"], (reply, d.log())
        res = d.handctl("daemon", "status", "--mqtt", f"mqtt://operator:op-secret@127.0.0.1:{d.port}")
        assert res.returncode == 0 and "armed" in res.stdout, res.stdout + res.stderr
        assert not (d.state / "handbus" / "operator.json").exists()   # the file's accounts, no local one
    finally:
        d.stop()


# -- Mosquitto, shipped config -------------------------------------------------------------------
@pytest.fixture(scope="module")
def mosquitto(tmp_path_factory):
    m = Mosquitto(tmp_path_factory.mktemp("mosq-identity")).start()
    yield m
    m.stop()


def test_naming_the_old_predictable_client_id_takes_nothing_over(mosquitto, tmp_path):
    """Before: the id was hand-daemon-<rig>-<pid> and the pid was in the retained status, so a
    viewer connecting with it took the daemon's session (Mosquitto lets any account take over
    any client id). Now the id is random, new per connection and published nowhere."""
    with running_daemon(mosquitto, "m1", tmp_path) as d:
        status = d.wait_ready()
        guessed = f"hand-daemon-m1-{status['pid']}"
        squatter = subprocess.Popen(["mosquitto_sub", *mosquitto.auth("viewer"), "-i", guessed,
                                     "-t", "handbus/v1/m1/status", "-W", "6"], stdout=subprocess.DEVNULL)
        try:
            time.sleep(1.0)
            for _ in range(3):
                reply = cli_request(mosquitto, "operator", "m1", "info")
                assert reply and reply["ok"], (reply, d.log())
            mqtt = reply["result"]["mqtt"]
            assert mqtt["connects"] == 1 and mqtt["disconnects"] == 0, mqtt
            assert "hand-daemon-" not in json.dumps(reply["result"])
        finally:
            squatter.kill()
            squatter.wait()


def test_the_shipped_mosquitto_config_works_as_root_and_logs_denied_publish():
    """config/mosquitto as shipped (only the port changed): make_passwords.sh, then mosquitto
    -c config/mosquitto/mosquitto.conf from the checkout's top directory. Run as root (these
    tests usually are) Mosquitto drops to the user 'mosquitto' before reading the password
    file: it must still read it. A viewer's command is refused and logged as Denied PUBLISH."""
    import shutil
    import tempfile
    src = Path(__file__).resolve().parents[2] / "config" / "mosquitto"
    top = Path(tempfile.mkdtemp(prefix="handbus-shipped-"))
    proc = None
    try:
        top.chmod(0o755)              # a checkout the service user can walk into
        conf_dir = top / "config" / "mosquitto"
        conf_dir.mkdir(parents=True)
        for name in ("acl", "make_passwords.sh"):
            shutil.copy2(src / name, conf_dir / name)
        (top / "config").chmod(0o755)
        conf_dir.chmod(0o755)
        port = free_tcp_port()
        conf = (src / "mosquitto.conf").read_text()
        assert "listener 1883 127.0.0.1" in conf
        (conf_dir / "mosquitto.conf").write_text(conf.replace("listener 1883 127.0.0.1", f"listener {port} 127.0.0.1"))
        env = {**os.environ, "HANDBUS_DAEMON_PASSWORD": "d-pw", "HANDBUS_OPERATOR_PASSWORD": "o-pw",
               "HANDBUS_VIEWER_PASSWORD": "v-pw"}
        subprocess.run(["sh", "config/mosquitto/make_passwords.sh"], cwd=top, env=env, check=True,
                       capture_output=True, timeout=30)
        log = top / "mosquitto.log"
        proc = subprocess.Popen(["mosquitto", "-c", "config/mosquitto/mosquitto.conf"], cwd=top,
                                stdout=open(log, "wb"), stderr=subprocess.STDOUT)
        base = ["-h", "127.0.0.1", "-p", str(port), "-V", "mqttv5", "-q", "1"]
        deadline = time.monotonic() + 10
        ok = None
        while time.monotonic() < deadline and proc.poll() is None:
            ok = subprocess.run(["mosquitto_pub", *base, "-u", "operator", "-P", "o-pw", "-t", "handbus/v1/x/cmd/info",
                                 "-m", "{}"], capture_output=True, text=True, timeout=10)
            if ok.returncode == 0:
                break
            time.sleep(0.2)
        assert ok is not None and ok.returncode == 0, (ok and ok.stderr, log.read_text(errors="replace")[-2000:])
        denied = subprocess.run(["mosquitto_pub", *base, "-u", "viewer", "-P", "v-pw", "-t", "handbus/v1/x/cmd/arm",
                                 "-m", "{}"], capture_output=True, text=True, timeout=10)
        assert "not authorized" in (denied.stdout + denied.stderr).lower()
        deadline = time.monotonic() + 5
        while "Denied PUBLISH" not in log.read_text(errors="replace") and time.monotonic() < deadline:
            time.sleep(0.1)
        text = log.read_text(errors="replace")
        assert "Denied PUBLISH" in text and "handbus/v1/x/cmd/arm" in text, text[-2000:]
    finally:
        if proc is not None:
            proc.kill()
            proc.wait(10)
        shutil.rmtree(top, ignore_errors=True)
