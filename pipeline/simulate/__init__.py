"""The image simulator with ground truth.

Owns: crater morphology (``crater_profile``), the renderer (``render``) and the scenes,
suites and sidecars of simulated frames (``simulate``), pushbroom strips with truth
(``pushbroom``).
May import: ``core``, ``io``, ``geometry``, ``catalogue``, ``correct``.
"""
