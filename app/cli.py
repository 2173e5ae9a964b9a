"""The `seapose` command line: one sub-command a module in `app/commands/`."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

# name -> module; each module has HELP, add_arguments(parser) and run(args) -> int.
COMMANDS: dict[str, str] = {
    "serve": "app.commands.serve",
    "simulate": "app.commands.simulate",
    "record": "app.commands.record",
    "replay": "app.commands.replay",
    "detect": "app.commands.detect",
    "calibrate": "app.commands.calibrate",
    "client": "app.commands.client",
    "bench": "app.commands.bench",
    "export": "app.commands.export",
    "config": "app.commands.config",
    "doctor": "app.commands.doctor",
    "install-service": "app.commands.install_service",
    "tags": "app.commands.tags",
    "survey": "app.commands.survey",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="seapose", description="Underwater camera positioning.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, modname in COMMANDS.items():
        mod = importlib.import_module(modname)
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
