"""A real Mosquitto for the daemon tests: a free port on 127.0.0.1, the shipped ACL
(config/mosquitto/acl) and a password file made with mosquitto_passwd for the three
accounts. ``Mosquitto.url(account)`` is the URL a client of that account uses."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ACL = ROOT / "config" / "mosquitto" / "acl"
PASSWORDS = {"daemon": "daemon-secret", "operator": "operator-secret", "viewer": "viewer-secret"}


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def mosquitto_binary() -> str | None:
    return shutil.which("mosquitto") or next((p for p in ("/usr/sbin/mosquitto",) if Path(p).exists()), None)


class Mosquitto:
    def __init__(self, directory: Path, port: int | None = None, *, tls: dict | None = None):
        self.dir = Path(directory)
        self.port = port or free_tcp_port()
        self.tls = tls
        self.proc: subprocess.Popen | None = None
        self.passwd = self.dir / "passwd"
        self.conf = self.dir / "mosquitto.conf"
        self.log = self.dir / "mosquitto.log"

    def write_config(self) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        self.passwd.write_text("")
        for user, password in PASSWORDS.items():
            subprocess.run(["mosquitto_passwd", "-b", str(self.passwd), user, password], check=True,
                           capture_output=True)
        lines = ["per_listener_settings false", "allow_anonymous false", f"password_file {self.passwd}",
                 f"acl_file {ACL}", f"listener {self.port} 127.0.0.1", "persistence false",
                 "set_tcp_nodelay true", "log_dest stderr", "log_type all"]
        if os.geteuid() == 0:
            # Mosquitto run as root drops to the 'mosquitto' user, which cannot read pytest's
            # private tmp directories; stay the user that made the files.
            lines.append("user root")
        if self.tls:
            lines += [f"cafile {self.tls['ca']}", f"certfile {self.tls['cert']}", f"keyfile {self.tls['key']}"]
        self.conf.write_text("\n".join(lines) + "\n")

    def start(self) -> "Mosquitto":
        if not self.conf.exists():
            self.write_config()
        self._logf = open(self.log, "ab")
        self.proc = subprocess.Popen([mosquitto_binary(), "-c", str(self.conf)], stdout=self._logf,
                                     stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mosquitto exited: {self.log.read_text()[-2000:]}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return self
            except OSError:
                time.sleep(0.05)
        raise RuntimeError("mosquitto did not listen within 10 s")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self.proc = None
        if getattr(self, "_logf", None):
            self._logf.close()

    def url(self, account: str, scheme: str = "mqtt") -> str:
        return f"{scheme}://{account}:{PASSWORDS[account]}@127.0.0.1:{self.port}"

    def auth(self, account: str) -> list[str]:
        """mosquitto_pub/sub options for ``account``."""
        return ["-h", "127.0.0.1", "-p", str(self.port), "-u", account, "-P", PASSWORDS[account], "-V", "mqttv5"]
