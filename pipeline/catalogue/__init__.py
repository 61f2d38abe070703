"""The reference crater catalogue: build, select, correct regional offsets.

Owns: the unified catalogue and its cube/sphere/footprint selections (``catalogue``), its build
from the source catalogues (``build``), the regional offset field of a source
(``regional_offsets``).
May import: ``core``, ``geometry``.
"""
