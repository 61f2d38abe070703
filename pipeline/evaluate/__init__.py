"""What benchmarks, scripts and tests measure with; no stage imports it.

Owns: detector scoring (``detect_eval``), synthetic crater scenes and views, the joint fit of a
strip (``strip``), the reference pose from the WAC mosaic (``mosaic_registration``), the
learned detector's training data, rules and training (``detector_training``).
May import: any library package except ``run`` and ``cli``.
"""
