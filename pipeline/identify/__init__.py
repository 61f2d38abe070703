"""Science of stage ``identify``: detections matched to catalogue craters.

Owns: one image's identification, its mode and catalogue neighbourhood (``frame``); tracking
gates, RANSAC and the lost-in-space search (``identification``); their options and defaults
(``options``); the catalogue's triad index (``triad_index``).
May import: ``core``, ``geometry``, ``catalogue``, ``resect``.
"""
