"""Exception hierarchy of selenofix.

The command line turns an :class:`InputError` into one line on stderr and exit status 2;
any other :class:`SelenofixError` gives exit status 1.
"""

from __future__ import annotations

from pathlib import Path


class SelenofixError(Exception):
    """Base class of every error raised on purpose by selenofix."""


class InputError(SelenofixError, ValueError):
    """A user's input is wrong: a missing or unreadable file, a bad key, a bad value.

    Parameters
    ----------
    path : str or Path or None
        The file at fault (None when the fault is on the command line).
    problem : str
        What is wrong, in a few words; a message of several lines (a library's) is joined
        into one, since the command line prints one line.
    """

    def __init__(self, path: str | Path | None, problem: str):
        self.path = None if path is None else str(path)
        self.problem = " ".join(str(problem).split())
        super().__init__(f"{self.path}: {self.problem}" if self.path else self.problem)


class ConfigError(InputError):
    """A configuration file or ``--set`` override is wrong (unknown key, wrong type)."""


class StageError(SelenofixError):
    """A stage failed for a reason that is not the user's input."""
