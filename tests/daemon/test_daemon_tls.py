"""hand-daemon over TLS (mqtts://) to a real Mosquitto with a self-signed certificate made
by openssl: the daemon checks the broker's certificate against --tls-ca."""

from __future__ import annotations

import json
import shutil
import subprocess
import time

import pytest

from daemon_fixtures import DaemonProcess
from mosquitto import PASSWORDS, Mosquitto

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl not installed")


@pytest.fixture
def tls_broker(tmp_path):
    cert, key = tmp_path / "broker.crt", tmp_path / "broker.key"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(cert),
                    "-days", "1", "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1"],
                   check=True, capture_output=True)
    m = Mosquitto(tmp_path / "mosquitto", tls={"ca": cert, "cert": cert, "key": key}).start()
    m.ca = cert
    yield m
    m.stop()


def test_daemon_serves_over_tls_with_the_ca_checked(tls_broker, tmp_path):
    broker = tls_broker
    daemon = DaemonProcess(broker, "s1", tmp_path, "--tls-ca", str(broker.ca), url=broker.url("daemon", "mqtts"))
    try:
        status = None
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            time.sleep(0.3)
            out = subprocess.run(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(broker.port), "-V", "mqttv5",
                                  "--cafile", str(broker.ca), "-u", "viewer", "-P", PASSWORDS["viewer"],
                                  "-t", "handbus/v1/s1/status", "-C", "1", "-W", "2"], capture_output=True, text=True)
            status = json.loads(out.stdout) if out.stdout.strip() else None
            if status and status["state"] == "ready":
                break
            assert daemon.proc.poll() is None, daemon.log()
        assert status and status["state"] == "ready" and status["pid"] == daemon.proc.pid, daemon.log()
    finally:
        assert daemon.terminate() == 0, daemon.log()


def test_a_broker_certificate_from_another_ca_is_refused(tls_broker, tmp_path):
    broker = tls_broker
    other_ca, other_key = tmp_path / "other.crt", tmp_path / "other.key"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(other_key), "-out",
                    str(other_ca), "-days", "1", "-subj", "/CN=someone-else"], check=True, capture_output=True)
    daemon = DaemonProcess(broker, "s2", tmp_path, "--tls-ca", str(other_ca), url=broker.url("daemon", "mqtts"))
    try:
        deadline = time.monotonic() + 90
        while "CERTIFICATE_VERIFY_FAILED" not in daemon.log() and time.monotonic() < deadline:
            assert daemon.proc.poll() is None, daemon.log()
            time.sleep(0.3)
        assert "CERTIFICATE_VERIFY_FAILED" in daemon.log()
        out = subprocess.run(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(broker.port), "-V", "mqttv5",
                              "--cafile", str(broker.ca), "-u", "viewer", "-P", PASSWORDS["viewer"],
                              "-t", "handbus/v1/s2/status", "-C", "1", "-W", "2"], capture_output=True, text=True)
        assert out.stdout.strip() == ""               # it never got through to publish anything
    finally:
        assert daemon.terminate() == 0, daemon.log()
