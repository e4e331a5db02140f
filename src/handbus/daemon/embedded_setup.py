"""The embedded broker as hand-daemon starts it (no --mqtt): who may log in, what each may do.

Three set-ups (docs/security.md has the full table):

- default: the local operator credential (credentials.py, made on first start) may command;
  anonymous clients may only watch status, telemetry and events (``DEFAULT_ACL``);
- ``--broker-password-file``: the file's accounts; anonymous clients are refused (as Mosquitto
  does once a password file is set); without ``--broker-acl-file`` every account in it is an
  operator (commands, status, telemetry, events, its own replies);
- ``--broker-acl-file``: its rules replace the default ones, for the file's accounts or, with
  no password file, for the local operator credential and anonymous clients.

In every set-up the daemon logs in to its own broker as ``DAEMON_USER`` with a password made
at this start and kept in memory, and that account has ``DAEMON_RULES`` whatever the files say:
so the files can neither lock the daemon out nor hand its rights (replies, status) to anyone.
"""

from __future__ import annotations

import logging
from pathlib import Path

from handbus.mqtt_broker import AccessControl, EmbeddedBroker, PasswordFile
from handbus.daemon import credentials as cr
from handbus.daemon.mqtt_link import BrokerUrl

log = logging.getLogger(__name__)

HOST = "127.0.0.1"


#: The daemon's rights on any set-up: commands in; status, telemetry, events, replies out.
DAEMON_RULES = """\
topic read handbus/v1/+/cmd/#
topic write handbus/v1/+/status
topic write handbus/v1/+/telemetry/#
topic write handbus/v1/+/events/#
topic write handbus/v1/+/reply/#
"""
#: Watching a rig: what anonymous clients get by default.
WATCH_RULES = """\
topic read handbus/v1/+/status
topic read handbus/v1/+/telemetry/#
topic read handbus/v1/+/events/#
"""
OPERATOR_RULES = "topic write handbus/v1/+/cmd/#\n" + WATCH_RULES
#: A client reads only the replies addressed to it: reply/<its user name>/<its client id>.
REPLY_PATTERN = "pattern read handbus/v1/+/reply/%u/%c\n"
#: The default set-up, in Mosquitto's acl_file format (the lines before a "user" are anonymous).
DEFAULT_ACL = (f"# anonymous: watch only\n{WATCH_RULES}\nuser {cr.OPERATOR_USER}\n{OPERATOR_RULES}\n"
               f"{REPLY_PATTERN}")


def operator_rules_for(users: list[str]) -> str:
    """An ACL giving each of ``users`` the operator's rules (and nothing to anonymous clients)."""
    return "".join(f"user {user}\n{OPERATOR_RULES}\n" for user in users) + REPLY_PATTERN


def embedded_security(password_file: Path | None, acl_file: Path | None,
                      daemon: cr.Credential) -> tuple[PasswordFile, AccessControl, bool, str]:
    """(accounts, rules, allow anonymous, a line for the log) of one set-up."""
    if password_file is not None:
        passwords = PasswordFile.load(password_file)
        anonymous, who = False, f"accounts of {password_file}, anonymous refused"
    else:
        operator, done = cr.ensure_credential()
        if done.startswith("replaced"):
            log.warning("local operator credential %s %s", operator.path, done)
        passwords = PasswordFile({}, str(operator.path)).with_account(operator.username, operator.password)
        anonymous, who = True, f"local operator credential {operator.path} ({done}), anonymous may watch"
    if acl_file is not None:
        acl, rules = AccessControl.load(acl_file), f"rules of {acl_file}"
    elif password_file is not None:
        acl = AccessControl.parse(operator_rules_for(passwords.users), "<every account an operator>")
        rules = "every account an operator"
    else:
        acl, rules = AccessControl.parse(DEFAULT_ACL, "<default rules>"), "default rules"
    passwords = passwords.with_account(daemon.username, daemon.password)
    acl = acl.with_fixed_user(daemon.username, DAEMON_RULES)
    return passwords, acl, anonymous, f"{who}; {rules}"


def make_embedded_broker(port: int, password_file: Path | None, acl_file: Path | None,
                         daemon: cr.Credential) -> tuple[EmbeddedBroker, str]:
    """The broker of one set-up, not started, and a line for the log. RuntimeError saying what
    to do when the local operator credential file cannot be made."""
    try:
        passwords, acl, anonymous, summary = embedded_security(password_file, acl_file, daemon)
    except OSError as exc:
        raise RuntimeError(f"embedded broker: cannot make the local operator credential in "
                           f"{cr.credential_path().parent}: {exc}; set $XDG_STATE_HOME to a "
                           f"writable directory") from None
    return EmbeddedBroker(HOST, port, password_file=passwords, acl_file=acl, allow_anonymous=anonymous), summary


async def start_embedded_broker(port: int, password_file: Path | None = None,
                                acl_file: Path | None = None) -> tuple[EmbeddedBroker, BrokerUrl]:
    """In this process: the started broker and the URL (with the daemon's own credentials) to
    reach it. hand-daemon runs the same set-up in a process of its own (broker_child.py)."""
    daemon = cr.daemon_credential()
    broker, summary = make_embedded_broker(port, password_file, acl_file, daemon)
    try:
        await broker.start()
    except OSError as exc:
        raise RuntimeError(f"embedded broker: {exc}; or use the broker already there with "
                           f"--mqtt mqtt://USER:PASS@{HOST}:{port}") from None
    log.info("embedded broker on %s:%d: %s", HOST, broker.port, summary)
    return broker, BrokerUrl("mqtt", HOST, broker.port, daemon.username, daemon.password)
