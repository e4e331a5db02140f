"""The handctl commands, one module each (see handbus/handctl/handctl.py)."""
