"""Science of stage ``detect``: crater detection on a corrected image.

Owns: candidate generation (``crater_candidates``) and the rim-fitting detector with its
options and confidence (``crater_detection``), the learned detector run from its ONNX file
(``learned``).
May import: ``core``, ``io``, ``geometry``, ``correct``.
"""
