"""The ``selenofix`` command line: parses arguments, calls the library, prints.

Owns: the parser and its one-line errors (``main``), one module per sub-command
(``commands``). May import: every library package. Nothing imports it.
"""
