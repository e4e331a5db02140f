"""handctl scan: the nodes on the bus, their identity and NMT state, and the missing ones.

    handctl scan --rig rigs/reference.toml             # through the running hand-daemon (info)
    handctl scan --rig rigs/reference.toml --direct    # on the bus itself (no daemon running)
    handctl scan --direct --interface socketcan --channel can0    # any bus, no rig file

Direct: listens for heartbeats (--listen seconds), then reads each node's identity (drives:
SDO 0x1018 vendor/product/revision/serial and 0x1008 device name if present; F/T boards and
tactile arrays: their serial and status). With a rig file, nodes get their names from it and
every node it lists that did not answer is reported missing. Exit status: 0 every expected
node answered once, 1 some are missing (or no node at all answered, or a node id answered
twice: two nodes with one id, e.g. a second hand-sim on the bus), 2 bad input.
"""

from __future__ import annotations

import json
import sys

from handbus.cli_common import EXIT_FAILED, EXIT_PASSED
from handbus.handctl.tools.cli_support import add_target_arguments, daemon_client, run_async

NAME = "scan"
HELP = "list the nodes on the bus: identity, NMT state, missing nodes"
ORDER = 30


def add_arguments(parser) -> None:
    add_target_arguments(parser)
    parser.add_argument("--listen", type=float, default=1.0, metavar="S",
                        help="--direct: seconds to listen for heartbeats (default 1)")
    parser.add_argument("--sdo-timeout", type=float, default=0.3, metavar="S",
                        help="--direct: seconds to wait for each identity answer (default 0.3)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON document")


def _identity_text(identity: dict) -> str:
    if not identity:
        return "-"
    parts = []
    for key, label in (("vendor_id", "vendor"), ("product_code", "product"), ("revision", "revision")):
        if key in identity:
            parts.append(f"{label} 0x{identity[key]:08X}")
    if "serial" in identity:
        parts.append(f"serial {identity['serial']}")
    if identity.get("device_name"):
        parts.append(f"name {identity['device_name']!r}")
    if "streaming" in identity:
        parts.append("streaming" if identity["streaming"] else "not streaming")
    return ", ".join(parts)


def format_table(nodes: list[dict], missing: list[dict]) -> str:
    rows = [("node", "name", "kind", "NMT state", "identity")]
    for n in nodes:
        identity = ("ANSWERED TWICE: two nodes with this id (see below)" if n.get("answered_twice")
                    else _identity_text(n.get("identity") or {}))
        rows.append((str(n["node_id"]), n.get("name") or "(not in rig file)", n.get("kind") or "?",
                     n.get("nmt_state") or "-", identity))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(f"{c:<{w}}" for c, w in zip(r[:4], widths)) + "  " + r[4] for r in rows]
    for n in nodes:
        for note in n.get("notes") or ():
            lines.append(f"  note: {n.get('name') or n['node_id']}: {note}")
    for m in missing:
        lines.append(f"missing: {m.get('name')} ({m.get('kind')}, node {m['node_id']}): no heartbeat and no "
                     f"answer to its identity request")
    if not nodes:
        lines.append("no node answered: is the rig powered and on this bus (--interface/--channel/--port)?")
    return "\n".join(lines)


async def _direct(args) -> int:
    from handbus.handctl.tools.bus_scan import scan_bus
    from handbus.handctl.tools.direct_bus import open_direct, resolve_bus

    target = resolve_bus(args)
    async with open_direct(target, f"handctl scan (rig {target.rig_name or '-'})") as direct:
        result = await scan_bus(direct.pump, direct.spec, listen_s=args.listen, timeout_s=args.sdo_timeout)
    doc = result.as_dict()
    doc["source"] = "direct"
    return _report(args, doc)


async def _through_daemon(args) -> int:
    async with daemon_client(args) as daemon:
        info = await daemon.request("info")
    nodes = [dict(n) for n in info.get("nodes") or []]
    for n in nodes:     # the daemon names states as the NmtState enum does: OPERATIONAL
        if isinstance(n.get("nmt_state"), str):
            n["nmt_state"] = n["nmt_state"].lower().replace("_", "-")
    present = [n for n in nodes if n.get("nmt_state") not in (None, "missing", "offline")]
    missing = [n for n in nodes if n not in present]
    doc = {"nodes": present, "missing": missing, "source": "daemon", "rig": info.get("rig"),
           "state": info.get("state")}
    return _report(args, doc)


def _report(args, doc: dict) -> int:
    if args.json:
        json.dump(doc, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        if doc.get("source") == "daemon":
            print(f"rig {doc.get('rig')} ({doc.get('state')}), through hand-daemon")
        print(format_table(doc["nodes"], doc["missing"]))
    doubled = any(n.get("answered_twice") for n in doc["nodes"])
    return EXIT_FAILED if doc["missing"] or not doc["nodes"] or doubled else EXIT_PASSED


def run(args) -> int:
    return run_async(_direct(args) if args.direct else _through_daemon(args))
