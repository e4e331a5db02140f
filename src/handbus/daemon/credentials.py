"""The local operator credential: how one command stays the only step and the rig stays closed.

With no ``--mqtt`` the daemon runs its embedded broker on 127.0.0.1 and refuses commands
from clients without a password. So that ``handctl`` works without configuration, the
daemon creates, on its first start, an operator account in a file only its user can read
(the way Jupyter writes its token), and ``handctl`` reads the same file:

    $XDG_STATE_HOME/handbus/operator.json      (default ~/.local/state/handbus/operator.json)
    {"username": "operator", "password": "<43 random url-safe characters>"}

- the file is created atomically (written under a temporary name, mode 0600, then linked
  into place: two daemons starting at once end up with the same credential, never a half
  written one) and kept across restarts;
- it is never followed through a symlink, and a file that another user owns or that its
  group or others may read is not trusted: the daemon replaces it with a new credential
  (the old one may have leaked), a client refuses it and says how to fix it;
- the daemon's own account on its embedded broker (``DAEMON_USER``) is a new random
  password in memory at every start, never written anywhere;
- a client sends it only to a broker on this machine whose listening socket belongs to the
  same user (``listener_owner_problem``): any local user may listen on 127.0.0.1:1883 while
  the daemon is down, and must not collect the credential that way.

What each account may do on the embedded broker is in embedded_setup.py (docs/security.md).
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

FILE_NAME = "operator.json"
OPERATOR_USER = "operator"
#: hand-daemon's account on its own embedded broker (in memory only; no file can claim it).
DAEMON_USER = "hand-daemon"


class CredentialError(ValueError):
    """The credential file cannot be used; the message names the file and the fix."""


@dataclass(frozen=True)
class Credential:
    username: str
    password: str
    path: Path | None = None


def state_dir() -> Path:
    """$XDG_STATE_HOME/handbus, else ~/.local/state/handbus (the XDG base directory rule)."""
    base = os.environ.get("XDG_STATE_HOME")
    if not base or not os.path.isabs(base):
        base = os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "handbus"


def credential_path() -> Path:
    return state_dir() / FILE_NAME


def _private_problem(st: os.stat_result, path: Path) -> str | None:
    """Why a file with this stat must not be trusted as a secret (None: it may)."""
    if not stat.S_ISREG(st.st_mode):
        return f"{path} is not a regular file"
    if st.st_uid != os.geteuid():
        return f"{path} belongs to uid {st.st_uid}, not to this user (uid {os.geteuid()})"
    if st.st_mode & 0o077:
        return f"{path} may be read by others (mode {stat.S_IMODE(st.st_mode):04o}, must be 0600)"
    return None


def _read(path: Path) -> tuple[Credential | None, str | None]:
    """(credential, None), (None, why it is unusable), or (None, None) if there is no file."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except FileNotFoundError:
        return None, None
    except OSError as exc:          # ELOOP: a symlink
        return None, f"cannot open {path} ({exc.strerror}; a symlink is never followed)"
    with os.fdopen(fd, "rb") as f:
        problem = _private_problem(os.fstat(f.fileno()), path)
        if problem:
            return None, problem
        raw = f.read(4096)
    try:
        data = json.loads(raw)
        username, password = data["username"], data["password"]
        if not (isinstance(username, str) and isinstance(password, str) and username and len(password) >= 16):
            raise ValueError
    except (ValueError, KeyError, TypeError):
        return None, f"{path} is not a credential file (JSON with username and password)"
    return Credential(username, password, path), None


def load_credential(path: Path | None = None) -> Credential | None:
    """The local operator credential for a client (None if no daemon has made one yet).
    CredentialError if the file is there but not private to this user."""
    path = path or credential_path()
    credential, problem = _read(path)
    if problem:
        raise CredentialError(f"the local hand-daemon credential is not used: {problem}; remove it "
                              f"(rm {path}) and restart hand-daemon, which makes a new one")
    return credential


def ensure_credential(path: Path | None = None) -> tuple[Credential, str]:
    """The daemon's side: the credential in ``path``, made now if missing or untrusted.
    Returns it with what was done ("kept", "created" or "replaced: <why>")."""
    path = path or credential_path()
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    existing, problem = _read(path)
    if existing is not None:
        return existing, "kept"
    new = Credential(OPERATOR_USER, secrets.token_urlsafe(32), path)
    body = json.dumps({"username": new.username, "password": new.password,
                       "note": "made by hand-daemon for its embedded broker; handctl reads it "
                               "(docs/security.md)"}, indent=1).encode() + b"\n"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(body)
            f.flush()
            os.fsync(f.fileno())
        if problem is None:
            try:
                os.link(tmp, path)          # fails if another daemon made one meanwhile
            except FileExistsError:
                raced, why = _read(path)
                if raced is not None:
                    return raced, "kept"
                problem = why or "it appeared while this one was written"
            else:
                return new, "created"
        os.replace(tmp, path)               # untrusted: replaced (rename does not follow a symlink)
        return new, f"replaced: {problem}"
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def daemon_credential() -> Credential:
    """hand-daemon's account on its embedded broker: new at every start, in memory only."""
    return Credential(DAEMON_USER, secrets.token_urlsafe(32))


_LISTEN = "0A"      # TCP_LISTEN in /proc/net/tcp's "st" column


def listener_uids(port: int) -> set[int] | None:
    """The uids owning a TCP socket listening on ``port`` (any address), from /proc/net/tcp
    and tcp6; None where the kernel does not tell (no /proc: not Linux)."""
    uids: set[int] = set()
    seen = False
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        seen = True
        for line in lines:
            fields = line.split()
            if len(fields) > 7 and fields[3] == _LISTEN and int(fields[1].rsplit(":", 1)[1], 16) == port:
                uids.add(int(fields[7]))
    return uids if seen else None


def listener_owner_problem(port: int) -> str | None:
    """Why the local credential must not be sent to the broker on 127.0.0.1:``port`` (None:
    its listening socket is this user's, or the kernel does not say)."""
    uids = listener_uids(port)
    if not uids:
        return None         # nothing listens (the connect fails anyway) or not Linux
    others = sorted(uid for uid in uids if uid != os.geteuid())
    if others:
        return (f"port {port} on this machine is held by uid {others[0]}, not by this user (uid "
                f"{os.geteuid()}, who owns the local hand-daemon credential): another program may be "
                f"on hand-daemon's port, so the credential is not sent")
    return None
