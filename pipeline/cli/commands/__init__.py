"""Sub-commands of the ``selenofix`` command line.

Each module here defines ``register(add)`` (``_paths`` is not a command: the argparse types
of the paths a command writes); ``add(("catalogue", "select"), help=...)``
returns an :class:`argparse.ArgumentParser` for that (possibly nested) sub-command, and the
module sets ``parser.set_defaults(func=...)`` where ``func(args) -> int`` is the exit status.
Modules are discovered by :mod:`pipeline.cli.main`; nothing else needs editing to add a command.
"""
