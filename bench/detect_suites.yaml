# Simulator suites of bench/bench_detect.py beyond configs/suites.yaml (same format; read with
# yaml.safe_load by pipeline.simulate.simulate.render_suite(path=...)).
# lowsun: near-nadir frames under the Sun of the Apollo 15 Metric frames AS15-M-0297/0298
# (elevation 19-26 deg, incidence 64-71 deg), for the along-Sun centre bias of the detector.

regions:          # [lat_min, lat_max, lon_min, lon_max], deg (as configs/suites.yaml)
  maria:
    - [25, 45, -30, -5]
    - [18, 35, 8, 28]
    - [0, 15, 20, 40]
    - [10, 20, 52, 66]
    - [0, 30, -65, -40]
    - [-25, -15, -25, -10]
  highlands:
    - [-55, -15, -5, 30]
    - [-40, -10, 0, 20]
    - [-15, 15, 150, 180]

suites:
  lowsun:
    config: {width: 768, height: 768, fov_deg: 50.0, distractor_n1_per_km2: 0.02}
    scene: {region: {choice: [maria, highlands]}, gsd_m: {log: [50, 400]},
            off_nadir_deg: [0, 5], look_azimuth_deg: [0, 360], sun_elevation_deg: [12, 30],
            sun_azimuth_deg: [0, 360]}
