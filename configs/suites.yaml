# Simulator suites for `selenofix simulate suite NAME --n N --seed S --out DIR`.
# Read with yaml.safe_load. A scene key is a value, [lo, hi] (uniform), {log: [lo, hi]}
# (log-uniform) or {choice: [...]}; image i of a suite draws from default_rng([seed, i]), so
# the same (NAME, seed) always gives the same images, and --n only adds or drops images.
# `config` keys are pipeline.simulate.simulate.SimConfig fields; gsd_m sets the nadir altitude
# (alt = gsd * focal length in px) unless alt_km is given.

regions:          # [lat_min, lat_max, lon_min, lon_max], deg (planetocentric, east)
  maria:          # Imbrium, Serenitatis, Tranquillitatis, Crisium, Procellarum, Nubium
    - [25, 45, -30, -5]
    - [18, 35, 8, 28]
    - [0, 15, 20, 40]
    - [10, 20, 52, 66]
    - [0, 30, -65, -40]
    - [-25, -15, -25, -10]
  highlands:      # southern near side, central far side highlands
    - [-55, -15, -5, 30]
    - [-40, -10, 0, 20]
    - [-15, 15, 150, 180]
  nearside:
    - [-50, 50, -70, 70]
  farside:
    - [-50, 50, 110, 180]
    - [-50, 50, -180, -110]
  wang_tile:      # the 30 x 30 deg tile of the Wu/Wang 2022 catalogue (D >= 1 km) in the unified one
    - [32, 58, 92, 118]
  mid_latitudes:  # inside the LROC 5-20 km catalogue's |lat| < 60 coverage
    - [-55, 55, -180, 180]
  north_pole:
    - [78, 86, -180, 180]
  south_pole:
    - [-86, -78, -180, 180]

suites:
  tiny:                 # for tests: 128 x 128, quick
    config: {width: 128, height: 128, fov_deg: 12.0}
    scene:
      region: {choice: [maria, highlands]}
      gsd_m: [150, 300]
      off_nadir_deg: [0, 20]
      look_azimuth_deg: [0, 360]
      sun_elevation_deg: [15, 45]
      sun_azimuth_deg: [0, 360]

  nadir_high_sun:
    config: {width: 1024, height: 1024, fov_deg: 50.0}
    scene: {region: nearside, gsd_m: [50, 400], sun_elevation_deg: [45, 70],
            sun_azimuth_deg: [0, 360]}

  nadir_low_sun:
    config: {width: 1024, height: 1024, fov_deg: 50.0}
    scene: {region: nearside, gsd_m: [50, 400], sun_elevation_deg: [3, 15],
            sun_azimuth_deg: [0, 360]}

  oblique:
    config: {width: 1024, height: 1024, fov_deg: 50.0}
    scene: {region: nearside, gsd_m: [50, 400], off_nadir_deg: [20, 40],
            look_azimuth_deg: [0, 360], sun_elevation_deg: [10, 40], sun_azimuth_deg: [0, 360]}

  maria:
    config: {width: 1024, height: 1024, fov_deg: 50.0, distractor_n1_per_km2: 0.01}
    scene: {region: maria, gsd_m: {log: [50, 400]}, off_nadir_deg: [0, 30],
            look_azimuth_deg: [0, 360], sun_elevation_deg: [5, 50], sun_azimuth_deg: [0, 360]}

  highlands:
    config: {width: 1024, height: 1024, fov_deg: 50.0, distractor_n1_per_km2: 0.05}
    scene: {region: highlands, gsd_m: {log: [50, 400]}, off_nadir_deg: [0, 30],
            look_azimuth_deg: [0, 360], sun_elevation_deg: [5, 50], sun_azimuth_deg: [0, 360]}

  farside:
    config: {width: 1024, height: 1024, fov_deg: 50.0, distractor_n1_per_km2: 0.05}
    scene: {region: farside, gsd_m: {log: [50, 400]}, off_nadir_deg: [0, 30],
            look_azimuth_deg: [0, 360], sun_elevation_deg: [5, 50], sun_azimuth_deg: [0, 360]}

  poles:                # the Sun is always low there
    config: {width: 1024, height: 1024, fov_deg: 50.0, distractor_n1_per_km2: 0.05}
    scene: {region: {choice: [north_pole, south_pole]}, gsd_m: {log: [50, 400]},
            off_nadir_deg: [0, 20], look_azimuth_deg: [0, 360],
            sun_elevation_deg: [2, 12], sun_azimuth_deg: [0, 360]}

  distorted:            # lens distortion and fiducials: work for `correct`; 12-bit TIFF
    config: {width: 1024, height: 1024, fov_deg: 40.0, k1: -0.08, k2: 0.01, p1: 0.0005,
             p2: -0.0003, fiducials: true, bits: 12}
    scene: {region: nearside, gsd_m: [80, 300], off_nadir_deg: [0, 15],
            look_azimuth_deg: [0, 360], sun_elevation_deg: [10, 45], sun_azimuth_deg: [0, 360]}

  mixed:                # everything, for `make bench`
    config: {width: 1024, height: 1024, fov_deg: 50.0}
    scene:
      region: {choice: [maria, highlands, farside, north_pole, south_pole]}
      gsd_m: {log: [50, 400]}
      off_nadir_deg: [0, 40]
      look_azimuth_deg: [0, 360]
      sun_elevation_deg: [3, 60]
      sun_azimuth_deg: [0, 360]

  real_texture:         # the WAC mosaic draped on LOLA, ~2 km/px, Head 2010 craters as truth
    config: {width: 1024, height: 1024, fov_deg: 40.0, shading: mosaic, albedo: wac_full,
             albedo_scale: 1.0, albedo_offset: 0.0, catalogue_craters: false,
             distractors: false, roughness_rms_slope_deg: 0.0, truth_sources: [head2010],
             truth_min_diameter_px: 8.0, psf_sigma_px: 0.5, max_cells_per_pixel: 4.0}
    scene:
      region: {choice: [nearside, farside]}
      gsd_m: [1800, 2200]
      off_nadir_deg: [0, 15]      # from ~2800 km the Moon spans +-22 deg
      look_azimuth_deg: [0, 360]

  archive:              # make bench: a simulated archive for the batch benchmark (issue 8)
    config: {width: 512, height: 512, fov_deg: 40.0}
    scene: {region: nearside, gsd_m: [300, 400], off_nadir_deg: [0, 15],
            look_azimuth_deg: [0, 360], sun_elevation_deg: [10, 40], sun_azimuth_deg: [0, 360]}

  trn:                  # crater navigation from orbit (issue 6): where the catalogue (D >= 5 km
    #                     outside the Wang tile) resolves tens of craters per frame
    config: {width: 1024, height: 1024, fov_deg: 50.0, distractor_n1_per_km2: 0.05}
    scene: {region: mid_latitudes, gsd_m: [150, 400], off_nadir_deg: [0, 20],
            look_azimuth_deg: [0, 360], sun_elevation_deg: [10, 45], sun_azimuth_deg: [0, 360]}

  trn_dense:            # the same at lower altitude over the dense (D >= 1 km) Wang tile
    config: {width: 1024, height: 1024, fov_deg: 50.0, distractor_n1_per_km2: 0.05}
    scene: {region: wang_tile, gsd_m: [60, 150], off_nadir_deg: [0, 20],
            look_azimuth_deg: [0, 360], sun_elevation_deg: [10, 45], sun_azimuth_deg: [0, 360]}
