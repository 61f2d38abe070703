"""Science of stage ``correct``: geometric and photometric correction.

Owns: interior orientation, distortion removal and the corrected-to-raw mapping
(``correction``, with its kornia backend), the photometric models (``photometry``, which
the simulator also renders with), and one frame through all of them with its options
(``frame``: ``correct_frame``, ``CorrectOptions``), the LROC empirical function of ISIS's
``lronacpho`` (``lroc_empirical``).
May import: ``core``, ``geometry``, ``io``.
"""
