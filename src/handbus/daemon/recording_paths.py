"""Where ``record_start`` may write: under the daemon's recording directory, nowhere else.

A client names a directory relative to that root (``{"dir": "run1"}`` or ``"2026/run1"``);
the daemon refuses with ``forbidden_path`` anything that would land outside it: an
absolute path, ``~``, a ``..`` level, a NUL or backslash, or a path that leaves the root
through a symlink (checked on the resolved path before the directory is made, and again
after, so a link planted meanwhile is caught too). The root itself comes from the command
line (``--recordings-dir``, else ``--record``'s directory, else ./recordings), which is trusted.
"""

from __future__ import annotations

import os
from pathlib import Path, PurePosixPath

from handbus.daemon.commands import CommandError


def _refuse(requested: str, why: str, root: Path) -> CommandError:
    return CommandError("forbidden_path", f"record_start: dir {requested[:200]!r} {why}; give a name relative to "
                                      f"the daemon's recording directory {root} (e.g. \"run1\" or \"2026/run1\")")


def recording_dir(root: Path, requested: str | None, default_name: str) -> Path:
    """The directory to record into, made, and checked to be inside ``root``."""
    root = Path(root).resolve()
    name = default_name if requested is None else requested
    parts = PurePosixPath(name).parts
    if requested is not None:
        if "\0" in name or "\\" in name:
            raise _refuse(requested, "contains a NUL or backslash", root)
        if os.path.isabs(name) or name.startswith("~"):
            raise _refuse(requested, "is absolute", root)
        if not parts or ".." in parts:
            raise _refuse(requested, "is empty or has a '..' level", root)
    target = root.joinpath(*parts)
    if not _inside(target.resolve(), root):
        raise _refuse(requested or name, "leads out of it through a symlink", root)
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CommandError("bad_params", f"record_start: cannot create {target}: {exc.strerror}") from None
    if not _inside(target.resolve(strict=True), root):          # a link made meanwhile
        raise _refuse(requested or name, "leads out of it through a symlink", root)
    return target


def _inside(path: Path, root: Path) -> bool:
    return path == root or path.is_relative_to(root)
