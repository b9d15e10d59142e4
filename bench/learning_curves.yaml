# Learning curves of candidate `small` configurations (issue "the benchmark shows the paper's
# effects", item 1): DGLSS with clean labels and at 50 % symmetric noise (L_wce weighted by the
# clean label frequencies, the released code's choice, and by the noisy ones), validated on the
# source's validation split every 40 steps, on 8 training scans so that 800 steps are 100
# epochs: long enough for a network that can memorise the noisy labels to do so. Run with
# bench/learning_curves.sh; the figures are in BENCHMARKS.md ("Learning curves").
name: learning-curves
profile: small
source: synthetic-kitti
targets: [synthetic-kitti]
base:
  method: dglss
  noise: {kind: symmetric}
  steps: 800
  eval_every: 40
  checkpoint_every: 200
  data: {train_scans: 8, eval_scans: 8}
axes:
  - cases:
      - {label: "MinkUNet14 w0.25 0.4 m", model: {arch: minkunet14, width: 0.25, voxel_size: 0.4}}
      - {label: "MinkUNet14 w0.5 0.4 m", model: {arch: minkunet14, width: 0.5, voxel_size: 0.4}}
      - {label: "MinkUNet18 w0.5 0.6 m", model: {arch: minkunet18, width: 0.5, voxel_size: 0.6}}
  - cases:
      - {noise.ratio: 0.0}
      - {noise.ratio: 0.5}
      - {noise.ratio: 0.5, loss.class_weights: noisy}
seeds: [0]
report: {layout: table2, columns: [label, noise.ratio, loss.class_weights]}
