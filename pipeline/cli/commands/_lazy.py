"""Help text read when it is shown: a command's ``--help`` that needs the library.

``selenofix --help`` imports every command module and builds every parser, so a module may
not import the heavy parts of the library to word its help. What only ``COMMAND --help``
shows (the suites of a file, the defaults a library module owns) is computed here when that
help is printed. Not a sub-command (no ``register``).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable


def help_epilog(parser: argparse.ArgumentParser, text: Callable[[], str]) -> None:
    """Append ``text()`` to ``parser``'s help, evaluated only when the help is formatted."""
    plain = parser.format_help

    def format_help() -> str:
        return f"{plain()}\n{text()}\n"

    parser.format_help = format_help  # type: ignore[method-assign]
