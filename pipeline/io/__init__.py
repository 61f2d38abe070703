"""Input and output: every file format selenofix reads or writes.

Owns: images (``imageio``), the ``selenofix.image/1`` sidecar, atomic writes, the images named
on the command line (``inputs``), ISIS cubes and control networks, SPICE kernels (``spice``,
through spiceypy), ASP ``.tsai`` cameras and
the stage files (``stagefiles``: the schema, reader and writer of craters.csv, matches.csv,
residuals.csv and fix.json, the writers of heights.csv and octants.csv).
May import: ``core``, ``geometry``.
"""
