"""The seed paper's catalogue science.

Owns: transformations between catalogues (``transform``), the full enumeration of term
subsets, Gauss-Markov regression diagnostics, spherical harmonics and the centre-of-figure
offset, inverse-distance-weighted heights (``idw``) and the Heights Comparison model.
May import: ``core``, ``geometry``.
"""
