# What keeps DuNe below the DGLSS baseline at 50 % noise on the synthetic domains? (issue "the
# benchmark shows the paper's effects", item 4.) bench/claims_noisy_weights.yaml removed the
# class-weight pull (loss.class_weights: noisy) and DuNe at 50 % stayed below DGLSS. DuNe is
# DGLSS plus PolarMix, NPN and L_FC with the weak branch at this noise level; this sweep adds
# the components to DGLSS one at a time under the same weights, so that the rows beside
# claims_noisy_weights.yaml's DGLSS and DuNe at 50 % show which one costs the points. A
# diagnostic: nothing here changes a default.
# Run with `sweep run bench/components_at_50.yaml --trainers 2`.
name: components-at-50
profile: small
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-nuscenes, synthetic-poss]
base:
  method: dglss
  noise: {kind: symmetric, ratio: 0.5}
  loss.class_weights: noisy
axes:
  - cases:
      - {label: "50% DGLSS + PolarMix", polarmix: true, npn: false}
      - {label: "50% DGLSS + NPN", polarmix: false, npn: true}
      - {label: "50% DGLSS + NPN + PolarMix", polarmix: true, npn: true}
seeds: [0, 1, 2]
report: {layout: table2, columns: [label, polarmix, npn, loss.class_weights]}
