# selenofix default configuration: one section per stage, plus body, catalogue and dem.
# Layer your own with --config FILE and override single keys with --set section.key=value.
# Every key here is typed and checked; this file must agree with the defaults in the code
# (tests/pipeline/core/test_config.py checks it).


correct:
  backend: opencv              # opencv | kornia (batched torch; GPU when present; pip install selenofix[gpu])
  device: auto                 # kornia only: auto | cpu | cuda
  interior: auto               # auto (fiducials for full Apollo Metric frames) | fiducials | none
  fiducial_layout: data/correct/apollo15_metric_fiducials.json
  fiducial_search_px: 12.0     # largest shift of a mark from its nominal place, px
  max_fiducial_rms_px: 1.5     # above: the fit is refused and the nominal orientation kept
  undistort: true              # resample onto an ideal distortion-free pinhole grid
  interpolation: linear        # linear | cubic (opencv backend)
  border_px: 4.0               # invalid band along the raw image's edges, px
  mark_margin_px: 2            # invalid margin around fiducial/reseau marks and nodata, px
  photometry: lunar_lambert    # lunar_lambert | lommel_seeliger | hapke | none
  hapke_band_nm: 604           # WAC band of the Hapke parameters (data/photometry/hapke_wac.json)
  reference_angles_deg: [30.0, 0.0, 30.0]   # incidence, emission, phase of the normalised image
  contrast: local              # local (Gaussian mean/std) | clahe | global | none
  contrast_sigma_px: 32.0      # scale of the local normalisation, px
  clahe_clip: 2.0
  mapping_step_px: 8           # grid step of mapping.npz, px
  max_attitude_sigma_deg: 10.0 # a larger prior attitude sigma = attitude unknown: no photometric angles, Sun from the image
  max_megapixels: 64.0         # larger images are refused before any work (about 0.27 GB per Mpx)

detect:
  min_diameter_px: 6.0
  max_diameter_fraction: 0.8   # largest crater, as a fraction of the image's smaller side
  scales_per_octave: 4         # template radii per factor 2
  ncc_threshold: 0.3           # lowest template correlation of a candidate
  ncc_sigma: 6.0               # ... at least ncc_sigma / template width (noise rejection)
  min_confidence: 0.5          # lowest confidence reported (a fitted probability, 0..1)
  max_candidates: 4000         # candidates kept for the rim fit, best first
  fit_ellipse: true
  n_rays: 48                   # rays of the rim fit
  max_craters: 0               # keep at most this many, best first (0: all)
  rectify: auto                # auto (oblique views seen along the vertical) | always | never
  rectify_min_tilt_deg: 5.0
  rectify_max_mpx: 4.0         # largest virtual nadir view, megapixels
  template_depth_ratios: [0.2] # depth/diameter of the template craters
  shallow_depth_ratios: [0.05] # a shallow (degraded) template family ...
  shallow_min_diameter_px: 16.0  # ... used for craters at least this large
  min_valid_fraction: 0.6      # valid share of a candidate's square (edge craters)
  amplitude_ref: 0.8           # pattern strength (vs the image's texture) for full confidence
  vote_min_diameter_px: 16.0   # smallest crater diameter, px, for gradient-voting candidates
  vote_threshold: 0.5          # lowest vote score of a vote candidate (.inf: off)
  sun_azimuth: auto            # the Sun in the image: prior (pose) | image (from the craters) | auto (image when correct has none)
  method: classic              # classic (templates and rim fit under the Sun) | learned (the network of docs/detector-model.md: no Sun needed; min_diameter_px, max_diameter_fraction apply)

identify:
  mode: auto                         # auto | tracking | lost
  max_shift_fraction: 0.25           # auto: tracking while 3-sigma prior shift < this x width
  gate_sigma_px: 1.0                 # scale of identify's gates per coordinate, px: the tracking gates' detection term, x 4 the RANSAC / guided matching threshold (wider than the detection noise resect.sigma_px)
  max_error_px: null                 # RANSAC / guided matching threshold, px (null: 4 x gate_sigma_px)
  match_sigma_rel: 0.03              # a match's centre noise grows by this x its diameter (catalogue + detection): the guided-matching gate grows with it (0: one threshold)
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
  lost_n_det_max: 100                # lost: the largest detections the triads are formed of
  lost_neighbours: 10                # ... each with pairs of its nearest neighbours on the ground (0: all triads)
  lost_max_tilt_deg: 18.0            # when the nadir model fails: camera tilts up to this tried ...
  lost_tilt_step_deg: 6.0            # ... in rings this far apart (0: nadir only)
  lost_ratio_tol: 0.015
  lost_size_log_tol: 0.35
  lost_max_hypotheses: 4000
  lost_verify_px: 6.0
  lost_nadir_tol_km: 15.0
  lost_n_det_first: 0                # lost: a first pass with this many largest detections (0: none)
  rim_centre_correction: true        # guided matching with the projected rim-ellipse centre
  debug_picture: true

resect:
  method: pycolmap                   # pycolmap | opencv-usac_magsac | opencv-ransac
  sigma_px: 0.55                     # detection centre noise floor per coordinate, px (measured: resect.md)
  sigma_rel: 0.011                   # ... plus this fraction of the detected diameter
  sigma_border_rel: 0.17             # ... times 1 + this x max(0, sigma_border_radii - m)^2 near the border (m: distance in detected radii; measured: resect.md)
  sigma_border_radii: 3.0
  cat_sigma_xy_rel: 0.03             # catalogue centre error along the surface, x diameter (real catalogues)
  cat_sigma_h_rel: 0.035             # catalogue centre height error (floor/rim), x diameter
  cat_sigma_h_max_km: 1.1            # ... at most this, km (crater depths saturate)
  cat_sigma_km: 0.05                 # floor of the catalogue's horizontal error, km
  cat_sigma_h_floor_km: 0.2          # floor of its height error (terrain the DEM smooths), km
  weighted: true                     # weighted ML refinement under that noise model
  max_error_px: 4.0                  # RANSAC inlier threshold, px
  min_inliers: 8
  min_hull_fraction: 0.05            # inliers' convex hull / image area
  chi2_alpha: 0.0001                 # residual test p-value threshold
  prior_alpha: 0.0001                # prior agreement p-value threshold
  max_position_sigma_prior: 0.5      # largest position sigma of a fix, x the prior's sigma
  max_position_sigma_km: 5.0         # a cap on the position sigma, km ...
  max_position_sigma_gsd: .inf       # ... and in nadir GSDs (alt / f); .inf: off, the precision is declared (resect.md)
  max_condition: 10000000000.0
  seed_unit_radius_km: 1738.1
  seed: 0
  track_axis: u                      # the image axis the ground track runs along (u or v): the along-track axis of fix.json's precision
  bias_sigma_px: 0.0                 # prior of a common image-plane shift (systematics), px; 0: none
  height_sigma_km: 0.0               # prior of a common crater-height offset, km; 0: none
  bias_alpha: 0.0001                 # p-value of the common-shift check
  cat_rim_height_rel: 0.03           # rim-plane height above the catalogue height, x diameter
  cat_rim_height_max_km: 1.5         # ... at most this, km
  rim_centre_correction: true        # remove the offset of the projected rim-ellipse centre
  snoop_alpha: 0.001                 # data snooping: drop the worst inlier below this p-value (0: off)
  readmit_alpha: 0.001               # matches outside the RANSAC threshold passing the chi2 test at this p-value join the inliers (0: off)
  reassociate: true                  # at the refined pose, detections identify left unmatched pair with unmatched catalogue craters, admitted by the same test
  reassociate_size_log: 0.7          # ... when their diameters agree within this (log)

heights:
  radius_r: 0.05               # selection radius / cube half-side, units of R (0.05 R = 87 km)
  shape: sphere                # sphere | cube (axis-aligned in ME)
  p: auto                      # IDW power, or auto: chosen by leave-one-out RMS over p_min..p_max
  p_min: 0.5
  p_max: 6.0
  p_step: 0.25
  min_ref: 3                   # fewest catalogue objects around a point for an estimate
  include_new: true            # also the detections that are not in the catalogue

body:
  radius_km: 1737.4            # the Moon as a sphere (IAU 2015 / LOLA); internal radius
  seed_unit_radius_km: 1738.1  # unit of the seed paper's xi, eta, zeta (output only)

catalogue:
  path: data/catalogue/unified.parquet   # relative paths: cwd first, then the project root

dem:
  path: data/dem/LDEM_4.LBL    # LOLA LDEM_4 (PDS3), heights above 1737.4 km
  lon_limit_deg: 180.0         # heights are compared only inside |lon| <= this
  lat_limit_deg: 90.0          # ... and |lat| <= this (the seed used 174 / 84 for Kaguya)
