"""The handctl commands, one module each (see hand_daemon/cli/handctl.py)."""
