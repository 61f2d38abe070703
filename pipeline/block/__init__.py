"""Joint adjustment of a block of overlapping frames (``selenofix block``).

Owns: the joint least squares of the frames' poses with shared crater offsets, the
catalogue's regional offset, tie points and the orbit (``adjust``), synthetic strips with known
answers (``synthetic``).
May import: ``core``, ``geometry``, ``io``, ``catalogue``, ``science``, ``correct``, ``resect``.
"""
