"""Science of stage ``resect``: the camera pose from identified craters.

Owns: the pose estimators, covariance, CRLB and integrity checks (``resection``), the noise
model of detections and catalogue craters (``noise``), the robust refinement with data
snooping and re-association on a ``Matches`` set (``refine``), the line-scan fix of
polynomial position and attitude corrections (``linescan_resection``).
May import: ``core``, ``geometry``, ``catalogue``.
"""
