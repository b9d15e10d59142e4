# The ablation's last row (10% DuNe, strong branch, seed 0) alone: one run to profile the whole
# training and evaluation path under `perf record` (BENCHMARKS.md, "Trainers on their own
# threads"). Its run id is the ablation's, so its scores equal that row's seed 0.
name: prof
profile: small
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-nuscenes, synthetic-poss]
base:
  method: dune
  noise: {kind: symmetric, ratio: 0.1}
  branch: strong
axes:
  - cases:
      - {label: "10% DuNe"}
seeds: [0]
