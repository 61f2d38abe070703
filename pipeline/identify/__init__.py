"""Science of stage ``identify``: detections matched to catalogue craters.

Owns: tracking gates, RANSAC and the lost-in-space search (``identification``), the
catalogue's triad index (``triad_index``).
May import: ``core``, ``geometry``, ``catalogue``, ``resect``.
"""
