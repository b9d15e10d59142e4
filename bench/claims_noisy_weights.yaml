# Why do claims.yaml's Table II claims fail at this scale? (issue "the benchmark shows the paper's
# effects", item 4.) TCL, the only method whose loss replaces the class-weighted CE, came out above
# DGLSS at 10 % and 50 % noise and above DuNe at 50 %; BENCHMARKS.md's section "Class weights under
# symmetric noise" predicts that L_wce with the released (clean-frequency) weights pulls a network
# that fits 10-50 % noisy labels to one rare class. This sweep repeats the weighted-CE methods of
# claims.yaml, DGLSS and DuNe at 10 % and 50 %, with the noisy-label weights, under which no class
# flips: if the weights are the cause, these rows rise and the ranking against TCL changes. A
# diagnostic beside the shipped setting, not a replacement for it: the default stays the released
# code's `clean`. Run with `sweep run bench/claims_noisy_weights.yaml --trainers 2`.
name: claims-noisy-weights
profile: small
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-nuscenes, synthetic-poss]
base:
  loss.class_weights: noisy
axes:
  - cases:
      - {method: dglss, noise.ratio: 0.1}
      - {method: dglss, noise.ratio: 0.5}
      - {method: dune, noise.ratio: 0.1}
      - {method: dune, noise.ratio: 0.5}
overrides:
  - when: {method: dune, noise.ratio: {le: 0.2}}
    set: {branch: strong}
  - when: {method: dune, noise.ratio: {ge: 0.5}}
    set: {branch: weak}
seeds: [0, 1, 2]
report: {layout: table2, columns: [method, noise.ratio, loss.class_weights]}
