"""The ``selenofix`` command line: a thin layer over the library.

Sub-commands live in :mod:`pipeline.cli.commands`, one module each, discovered here. A user's
mistake (:class:`~pipeline.core.errors.InputError`) prints one line on stderr and exits 2; any other
failure exits 1.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence

from pipeline import __version__
from pipeline.cli import commands
from pipeline.core.errors import InputError, SelenofixError

PROG = "selenofix"


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        # the command line prints "selenofix: error: " before it: name the sub-command only
        command = self.prog.removeprefix(PROG).strip()
        raise InputError(None, f"{command}: {message}" if command else message)


def build_parser() -> argparse.ArgumentParser:
    """The parser with every discovered sub-command."""
    parser = _Parser(prog=PROG, description="Register orbital images of the Moon to a crater "
                     "catalogue and fix where the camera was.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    groups: dict[tuple[str, ...], argparse._SubParsersAction] = {
        (): parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)}
    parsers: dict[tuple[str, ...], argparse.ArgumentParser] = {(): parser}

    def add(path: tuple[str, ...] | str, *, help: str = "") -> argparse.ArgumentParser:
        path = (path,) if isinstance(path, str) else tuple(path)
        for depth in range(1, len(path)):
            prefix = path[:depth]
            if prefix not in parsers:
                sub = groups[prefix[:-1]].add_parser(prefix[-1], help=f"{prefix[-1]} commands")
                parsers[prefix] = sub
            if prefix not in groups:
                groups[prefix] = parsers[prefix].add_subparsers(
                    dest="_".join(prefix) + "_command", metavar="COMMAND", parser_class=_Parser)
        if path[:-1] not in groups:
            groups[path[:-1]] = parsers[path[:-1]].add_subparsers(metavar="COMMAND",
                                                                  parser_class=_Parser)
        p = groups[path[:-1]].add_parser(path[-1], help=help, description=help)
        parsers[path] = p
        return p

    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        if hasattr(module, "register"):
            module.register(add)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status (0 ok, 2 input error, 1 other)."""
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                            format="%(name)s: %(message)s")
        func = getattr(args, "func", None)
        if func is None:
            parser.print_help(sys.stderr)
            return 2
        return int(func(args) or 0)
    except InputError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except SelenofixError as exc:
        print(f"{PROG}: failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


def entry() -> None:
    """Console-script entry point."""
    sys.exit(main())


if __name__ == "__main__":
    entry()
