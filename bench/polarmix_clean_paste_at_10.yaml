# The ablation's PolarMix rows at 10 % noise (sweeps/ablation.yaml: DGLSS + PolarMix, DGLSS +
# NPN + PolarMix, DuNe with the strong branch, the released clean-frequency weights) with the
# rotate-paste choosing instances by the clean label (polarmix_variant: clean-paste; the pasted
# points keep their noisy labels), to set beside the ablation's rows, where PolarMix lowers the
# scores in the mean without separating (BENCHMARKS.md, "three seeds"). At 10 % noise the paper's
# paste still gives 38 % of the pasted points a wrong label (`cargo run --release --example
# polarmix_noise -p lidar`). A diagnostic that reads labels a method must not see: nothing here
# changes a default. Run with `sweep run bench/polarmix_clean_paste_at_10.yaml --trainers 2`.
name: polarmix-clean-paste-at-10
profile: small
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-nuscenes, synthetic-poss]
base:
  noise: {kind: symmetric, ratio: 0.1}
  polarmix: true
  polarmix_variant: clean-paste
axes:
  - cases:
      - {label: "10% DGLSS + PolarMix (clean paste)", method: dglss, npn: false}
      - {label: "10% DGLSS + NPN + PolarMix (clean paste)", method: dglss, npn: true}
      - {label: "10% DuNe (clean paste)", method: dune, branch: strong}
seeds: [0, 1, 2]
report: {layout: table4, columns: [label, polarmix, polarmix_variant, npn, branch]}
