"""Science of stage ``detect``: crater detection on a corrected image.

Owns: candidate generation (``crater_candidates``) and the rim-fitting detector with its
confidence (``crater_detection``).
May import: ``core``, ``io``, ``geometry``, ``correct``.
"""
