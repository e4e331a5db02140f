"""Session-wide isolation: nothing a test starts writes into the user's own state.

hand-daemon with its embedded broker writes the local operator credential under
$XDG_STATE_HOME/handbus/ (docs/security.md), and handctl reads it from there. Tests that
start a daemon without saying where would write the developer's real credential, and a
later test talking to another broker (a Mosquitto running as its own user) would then
be refused for it ("port held by uid ..."). So the whole session, and every process it
starts, gets a state directory of its own."""

from __future__ import annotations

import os
import tempfile

_STATE = tempfile.mkdtemp(prefix="handbus-test-state-")


def pytest_configure(config):
    os.environ["XDG_STATE_HOME"] = _STATE
