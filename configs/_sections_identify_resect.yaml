# Sections of stages identify and resect, to merge into configs/default.yaml (lead).
# They must agree with IdentifyConfig / ResectConfig (stages/identify.py, stages/resect.py);
# docs/identify.md and docs/resect.md explain each key.

identify:
  mode: auto                         # auto | tracking | lost
  max_shift_fraction: 0.25           # auto: tracking while 3-sigma prior shift < this x width
  sigma_px: 1.0                      # detection centre noise floor per coordinate, px
  max_error_px: 4.0                  # RANSAC / guided matching threshold, px
  gate_alpha: 0.0001                 # tracking: chi2 p-value of the position gates
  size_sigma: 0.2                    # sigma of log(detected / predicted diameter)
  size_gate_sigma: 3.5               # size gate in those sigmas
  min_inliers: 8
  min_diameter_km: 0.0               # catalogue craters smaller than this are ignored
  method: pycolmap                   # pycolmap | opencv-usac_magsac | opencv-ransac
  seed: 0
  index_path: ""                     # lost: a prebuilt index; "" = built and cached in OUT
  index_d_min_km: 4.0
  index_d_max_km: 80.0
  index_side_min_km: 10.0
  index_side_max_km: 70.0
  index_max_neighbours: 20
  lost_n_det_max: 30
  lost_ratio_tol: 0.015
  lost_size_log_tol: 0.35
  lost_max_hypotheses: 4000
  lost_verify_px: 6.0
  lost_nadir_tol_km: 15.0
  debug_picture: true

resect:
  method: pycolmap                   # pycolmap | opencv-usac_magsac | opencv-ransac
  sigma_px: 1.0                      # detection centre noise floor per coordinate, px
  sigma_rel: 0.0                     # ... plus this fraction of the detected diameter
  cat_sigma_xy_rel: 0.01             # catalogue centre error along the surface, x diameter
  cat_sigma_h_rel: 0.05              # catalogue centre height error (floor/rim), x diameter
  cat_sigma_h_max_km: 1.5            # ... at most this, km (crater depths saturate)
  cat_sigma_km: 0.05                 # floor of both catalogue errors, km
  weighted: true                     # weighted ML refinement under that noise model
  max_error_px: 4.0                  # RANSAC inlier threshold, px
  min_inliers: 8
  min_hull_fraction: 0.05            # inliers' convex hull / image area
  chi2_alpha: 0.0001                 # residual test p-value threshold
  prior_alpha: 0.0001                # prior agreement p-value threshold
  max_position_sigma_km: 5.0
  max_position_sigma_gsd: 2.0        # ... and at most this many nadir GSDs (alt / f)
  max_condition: 10000000000.0
  seed_unit_radius_km: 1738.1
  seed: 0
