# The seeds of the benchmarks: which data each was measured on, and whether that data was used
# to choose the method (issue 31). scripts/make_results_table.py writes each number's status
# into docs/benchmarks.md; tests/e2e/test_bench_results.py checks that every seed recorded in
# bench/results/*.json is registered here.
#
# status:
#   tuning    the method (parameters, thresholds, noise model) was chosen on this data
#   seen      meant to be held out, but looked at before the method was frozen
#   held_out  drawn after the method was frozen and never used to choose anything
#   timing    speed or resources only: no choice depends on the data
# reserved: seeds no one has looked at, for the next re-measurement of a frozen method; a
# seed moves from reserved to a suite (held_out) when it is first run, never back.

benchmarks:
  detect:
    script: bench/bench_detect.py
    seed: 5
    status: seen
    note: >-
      The detector's version 2 was tuned on the same suites rendered with seed 7
      (detect_seed7.json, detect_v1_seed7.json); seed 5 was meant to be held out, but one
      intermediate seed-5 run was seen before the rim-level decision (docs/detect.md,
      "Tuning and held-out sets"). The real frame AS15-M-0297 took part in that decision.
    tuning_seeds: [7]
    reserved: [2031, 2032]
  detect_learned:
    script: bench/bench_detect_learned.py
    seed: 5
    status: seen
    note: >-
      the learned detector was trained with seed 25 on views outside the benchmark's boxes
      (docs/detector-model.md); it is measured on the same seed-5 frames as the classic
      detector, which were seen while that one was tuned
    tuning_seeds: [25]
  fix:
    script: bench/bench_fix.py
    seed: 0
    suites:
      tracking:
        seed: 0
        status: tuning
        note: the 200 random views identify and resect were developed on
      tracking_15plus:
        seed: 10
        status: tuning
        note: identify version 9 was made on these views (bench_fix.py's docstring)
      tracking_15plus_heldout:
        seed: 20
        status: held_out
        note: 1,000 views drawn after the method was made, none looked at before
      lost:
        seed: 1
        status: tuning
        note: lost_15plus uses seed 11, the same method's development views
      simulated:
        seed: 0
        status: tuning
        note: >-
          the rendered suites (highlands, maria, trn, trn_dense) the noise model was chosen
          on: their fix rates are in-sample (issue 31)
      apollo:
        seed: 0
        status: seen
        note: the four real frames' prior draws; the frames took part in development
    reserved: [2041, 2042]
  batch:
    script: bench/bench_batch.py
    seed: 8
    status: timing
  catalogue:
    script: bench/bench_catalogue.py
    seed: 0
    status: timing
  enumeration:
    script: bench/bench_enumeration.py
    seed: 0
    status: timing
  render:
    script: bench/bench_render.py
    status: timing
  sample_run:
    script: bench/bench_sample_run.py
    status: timing

# every result file that records a seed, the seed it records and the status of its data
results:
  batch.json: {seed: 8, status: timing}
  catalogue.json: {seed: 0, status: timing}
  dem.json: {seed: 0, status: timing}
  detect.json: {seed: 5, status: seen}
  detect_before.json: {seed: 5, status: seen}
  detect_learned.json: {seed: 5, status: seen}
  detect_v1.json: {seed: 5, status: seen}
  detect_seed7.json: {seed: 7, status: tuning}
  detect_seed7_fit.json: {seed: 7, status: tuning}
  detect_v1_seed7.json: {seed: 7, status: tuning}
  enumeration.json: {seed: 0, status: timing}
  fix.json: {seed: 0, status: "per suite: benchmarks.fix.suites"}
  identify_stage_time.json: {seed: 0, status: timing}
