# Is PolarMix's cost at 50 % noise its paste picking "instances" by the noisy label? (issue "the
# benchmark shows the paper's effects", item 4.) bench/components_at_50.yaml found PolarMix is
# what keeps DuNe below DGLSS at 50 % noise, and bench/polarmix_clean.yaml that without noise
# PolarMix costs next to nothing. Here the rotate-paste picks the partner's instance points by
# their clean label (polarmix_variant: clean-paste; the pasted points keep their noisy labels),
# under the same setting as components_at_50.yaml, so the rows sit beside its DGLSS + PolarMix,
# DGLSS + NPN + PolarMix and DuNe. A diagnostic that reads labels a method must not see: nothing
# here changes a default. `cargo run --release --example polarmix_noise -p lidar` counts the
# wrong labels among the pasted points for each variant.
# Run with `sweep run bench/polarmix_clean_paste.yaml --trainers 2`.
name: polarmix-clean-paste
profile: small
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-nuscenes, synthetic-poss]
base:
  method: dglss
  noise: {kind: symmetric, ratio: 0.5}
  loss.class_weights: noisy
  polarmix: true
  polarmix_variant: clean-paste
axes:
  - cases:
      - {label: "50% DGLSS + PolarMix (clean paste)", npn: false}
      - {label: "50% DGLSS + NPN + PolarMix (clean paste)", npn: true}
      - {label: "50% DuNe weak (clean paste)", method: dune, branch: weak}
seeds: [0, 1, 2]
report: {layout: table2, columns: [label, polarmix, polarmix_variant, npn, loss.class_weights]}
