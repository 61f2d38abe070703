# selenofix default configuration: one section per stage, plus body, catalogue and dem.
# Layer your own with --config FILE and override single keys with --set section.key=value.
# Every key here is typed and checked; this file must agree with the defaults in the code
# (tests/pipeline/test_config.py checks it).

body:
  radius_km: 1737.4            # the Moon as a sphere (IAU 2015 / LOLA); internal radius
  seed_unit_radius_km: 1738.1  # unit of the seed paper's xi, eta, zeta (output only)

catalogue:
  path: data/catalogue/unified.parquet   # relative paths: cwd first, then the project root

dem:
  path: data/dem/LDEM_4.LBL    # LOLA LDEM_4 (PDS3), heights above 1737.4 km
  lon_limit_deg: 180.0         # heights are compared only inside |lon| <= this
  lat_limit_deg: 90.0          # ... and |lat| <= this (the seed used 174 / 84 for Kaguya)
