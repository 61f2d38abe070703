# A layer for images rendered by `selenofix simulate` (use: --config configs/simulator.yaml).
# The simulator draws the catalogue craters exactly where the catalogue puts them, so the
# catalogue's horizontal error is only the renderer's (measured on 234 truth files: 0.0025-0.006 D,
# docs/resect.md), not the 2-4 % of D that real catalogues show against each other. Its own
# frame-common systematics (detector centre offset <= 0.5 px per image, rim plane ~0.1 km) are
# carried as nuisances: without them, frames with hundreds of matched craters get covariances
# too small for these sub-pixel biases (bench_fix.py, trn_dense: NEES 5.9 -> 3.2, docs/identify.md).
resect:
  cat_sigma_xy_rel: 0.005
  bias_sigma_px: 0.5
  height_sigma_km: 0.1
