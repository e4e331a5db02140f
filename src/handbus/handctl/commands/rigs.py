"""handctl rigs: the rigs that ship with handbus, and a copy of one to start a real rig's file.

    handctl rigs                             # name, description, nodes, file of each packaged rig
    handctl rigs --json
    handctl rigs copy reference my_lab/      # my_lab/reference.toml + my_lab/calibration/
    handctl rigs copy reference my_lab/gripper.toml

Every tool takes a packaged rig by name (`--rig reference`) or a rig file by path. A copy
keeps working where it lands: its MuJoCo model is found in the package by name, and its
calibration directory is copied beside it. Edit the copy's [bus] table and nodes for the
real rig (docs/protocol.md, the comments in the file). Exit status: 0 done, 2 bad input.
"""

from __future__ import annotations

import json
from pathlib import Path

from handbus.cli_common import EXIT_PASSED, BadInput
from handbus.errors import ConfigError
from handbus.rig_catalog import DEFAULT_RIG, copy_rig, packaged_rigs
from handbus.rig_file import load_rig

NAME = "rigs"
HELP = "list the packaged rigs (--rig NAME), or copy one out as a starting point"
ORDER = 15


def add_arguments(parser) -> None:
    parser.add_argument("action", nargs="?", choices=["list", "copy"], default="list",
                        help="list (default) or copy")
    parser.add_argument("rig", nargs="?", help="copy: the packaged rig's name")
    parser.add_argument("dest", nargs="?", type=Path, help="copy: a directory, or a .toml file name")
    parser.add_argument("--json", action="store_true", help="list: print one JSON document")


def _listing() -> list[dict]:
    rows = []
    for name, path in packaged_rigs().items():
        spec = load_rig(path)
        rows.append({"name": name, "default": name == DEFAULT_RIG,
                     "description": spec.description, "nodes": len(spec.nodes),
                     "bus": spec.bus.get("interface"), "clock": spec.clock.mode, "file": str(path)})
    return rows


def run(args) -> int:
    if args.action == "copy":
        if not args.rig or args.dest is None:
            raise BadInput("usage: handctl rigs copy NAME DEST (e.g. handctl rigs copy reference my_lab/)")
        try:
            target = copy_rig(args.rig, args.dest)
        except ConfigError as exc:
            raise BadInput(str(exc)) from None
        print(f"copied rig {args.rig!r} to {target} (calibration files in {target.parent / 'calibration'}); "
              f"use it with --rig {target}")
        return EXIT_PASSED
    rows = _listing()
    if args.json:
        print(json.dumps(rows, indent=2))
        return EXIT_PASSED
    width = max(len(r["name"]) for r in rows) + 2
    for r in rows:
        mark = " (default)" if r["default"] else ""
        print(f"{r['name']:<{width}}{r['nodes']:>3} nodes  {r['clock']:<12} {r['description']}{mark}")
    print(f"\nuse one with --rig NAME; copy one out with: handctl rigs copy NAME DEST")
    return EXIT_PASSED
