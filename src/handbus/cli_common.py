"""What every handctl command shares: exit codes, the one-line usage errors, BadInput."""

from __future__ import annotations

import argparse

EXIT_PASSED, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class Parser(argparse.ArgumentParser):
    """argparse, but usage errors are one line (and exit 2 as argparse does)."""

    def error(self, message: str):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class BadInput(Exception):
    """What the user asked for cannot run: found before anything is built or moves. handctl
    prints the message and exits 2."""
