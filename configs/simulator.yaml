# A layer for images rendered by `selenofix simulate` (use: --config configs/simulator.yaml).
# The simulator draws the catalogue craters exactly where the catalogue puts them, so the
# catalogue's horizontal error is only the renderer's (measured on 234 truth files: 0.0025-0.006 D,
# docs/resect.md), not the 2-4 % of D that real catalogues show against each other.
resect:
  cat_sigma_xy_rel: 0.005
