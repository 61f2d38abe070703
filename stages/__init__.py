"""The pipeline stages, one module each: ``correct``, ``detect``, ``identify``, ``resect``,
``heights``.

Each module defines one :class:`pipeline.run.stage.Stage` subclass: its ``Config``, the files it
uses and writes, and a ``run`` that reads its inputs, calls the library and writes its outputs.
The registry (:mod:`pipeline.run.registry`) finds them; nothing else of the library imports
this package.
"""
