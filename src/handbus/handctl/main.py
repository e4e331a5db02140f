"""handctl: the command-line tools of handbus (experiments, and the rig's day-to-day tools).

    handctl run --list                  # the papers' experiments on the emulated rig
    handctl COMMAND --help              # what each command does

Each command is a module of handbus/handctl/commands/ with NAME, HELP, ORDER (its place in
this help), add_arguments(parser) and run(args) -> exit status; handctl finds them there, so
adding a command touches no other file. Exit status: 0 done/passed, 1 failed, 2 bad input
(said before anything moves), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from handbus.errors import HandbusError
from handbus.handctl import commands as _commands
from handbus.cli_common import EXIT_BAD_INPUT, EXIT_FAILED, BadInput, Parser


#: The daemon's error codes (docs/mqtt_api.md) that mean "what you typed is wrong".
BAD_INPUT_CODES = frozenset({"bad_params", "unknown_device", "unknown_command", "bad_json"})


def _command_modules() -> list:
    modules = [importlib.import_module(f"{_commands.__name__}.{info.name}")
               for info in pkgutil.iter_modules(_commands.__path__) if not info.name.startswith("_")]
    return sorted(modules, key=lambda m: (getattr(m, "ORDER", 100), m.NAME))


def _parser() -> tuple[argparse.ArgumentParser, dict]:
    doc_head, doc_rest = __doc__.split("\n\n", 1)
    p = Parser(prog="handctl", description=doc_head, epilog=doc_rest,
               formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="handctl_command", required=True, metavar="COMMAND", parser_class=Parser)
    handlers = {}
    for module in _command_modules():
        head, _, rest = (module.__doc__ or module.HELP).partition("\n\n")
        cmd = sub.add_parser(module.NAME, help=module.HELP, description=head, epilog=rest,
                             formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(cmd)
        handlers[module.NAME] = module.run
    return p, handlers


def main(argv: list[str] | None = None) -> int:
    parser, handlers = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:            # --help (0) or a usage error (2, already printed)
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    try:
        return handlers[args.handctl_command](args)
    except BadInput as exc:
        print(f"handctl: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except HandbusError as exc:          # the rig or the run failed: say what, no traceback
        # (anything else is a bug in a command: its traceback is what to look at)
        what = getattr(args, "name", None) or args.handctl_command
        print(f"handctl: {what}: {exc}", file=sys.stderr)
        # The daemon refusing what was typed (an unknown device, a value out of range) is
        # bad input, 2, exactly as when --direct finds it in the rig file.
        return EXIT_BAD_INPUT if getattr(exc, "code", None) in BAD_INPUT_CODES else EXIT_FAILED
    except KeyboardInterrupt:
        print("handctl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
