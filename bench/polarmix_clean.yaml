# Does PolarMix lower the DGLSS baseline even on clean labels? (issue "the benchmark shows the
# paper's effects", item 4; bench/components_at_50.yaml found PolarMix is what keeps DuNe below
# DGLSS at 50 % noise.) DGLSS + PolarMix at 0 % noise, 3 seeds, to set beside claims.yaml's DGLSS
# at 0 % (the same setting without PolarMix). A diagnostic: nothing here changes a default.
# Run with `sweep run bench/polarmix_clean.yaml --trainers 2`.
name: polarmix-clean
profile: small
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-nuscenes, synthetic-poss]
base:
  method: dglss
  noise: {kind: symmetric, ratio: 0.0}
  polarmix: true
seeds: [0, 1, 2]
report: {layout: table2, columns: [method, noise.ratio, polarmix]}
