"""Science of stage ``detect``: crater detection on a corrected image.

Owns: candidate generation (``crater_candidates``) and the rim-fitting detector with its
options and confidence (``crater_detection``).
May import: ``core``, ``io``, ``geometry``, ``correct``.
"""
