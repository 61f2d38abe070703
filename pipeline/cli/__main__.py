"""``python -m pipeline.cli``: the command line."""

from pipeline.cli.main import entry

entry()
