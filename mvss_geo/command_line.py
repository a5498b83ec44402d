"""Shared machinery of the `mvss` and `odometry` commands.

Each subcommand module defines `add_arguments(parser)` and `run(args) -> int`;
heavy imports (torch, open3d) happen inside `run`, so `--help` stays fast.
This is the one place that turns MvssError into an exit code.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys
from typing import Callable, Iterable


def make_main(prog: str, description: str, commands: dict[str, tuple[str, str]]) -> Callable[[list[str] | None], int]:
    """Build a `main(argv)` for a command whose subcommands are `name -> (module, one-line help)`."""

    def build_parser() -> argparse.ArgumentParser:
        parser = argparse.ArgumentParser(prog=prog, description=description)
        parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
        sub = parser.add_subparsers(dest="command", metavar="COMMAND")
        for name, (module, help_text) in commands.items():
            p = sub.add_parser(name, help=help_text, description=help_text,
                               formatter_class=argparse.ArgumentDefaultsHelpFormatter)
            p.set_defaults(_module=module)
            importlib.import_module(module).add_arguments(p)
        return parser

    def main(argv: list[str] | None = None) -> int:
        from mvss_geo.errors import MvssError

        parser = build_parser()
        args = parser.parse_args(argv)
        logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                            format="%(levelname)s %(name)s: %(message)s")
        if not getattr(args, "command", None):
            parser.print_help()
            return 2
        try:
            return int(importlib.import_module(args._module).run(args) or 0)
        except MvssError as exc:
            print(f"{prog} {args.command}: error: {exc}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print(f"{prog} {args.command}: interrupted", file=sys.stderr)
            return 130

    return main


def parse_key_values(items: Iterable[str] | None, flag: str = "option") -> dict:
    """["key=value", ...] -> dict; values are JSON where they parse ("3", "true", "[20,10,5]", "{...}"), else text.

    Raises:
        ConfigError: an item without "=" (the message names `flag` and the item).
    """
    import json

    from mvss_geo.errors import ConfigError

    out: dict = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{flag} {item!r}: expected KEY=VALUE")
        try:
            out[key.strip()] = json.loads(value)
        except ValueError:
            out[key.strip()] = value
    return out
