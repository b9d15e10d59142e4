# Can the candidate network memorise at all? bench/learning_curves.yaml's MinkUNet14 at width 0.5
# and 0.4 m voxels on 2 training scans instead of 8, so that 800 steps are 400 epochs: DGLSS with
# clean labels and at 50 % symmetric noise under the noisy labels' class weights (the clean
# weights' collapse is explained in BENCHMARKS.md, "Class weights under symmetric noise").
# Run with bench/learning_curves.sh bench/learning_curves_2scans.yaml /tmp/learning-curves-2scans.
name: learning-curves-2scans
profile: small
source: synthetic-kitti
targets: [synthetic-kitti]
base:
  method: dglss
  noise: {kind: symmetric}
  steps: 800
  eval_every: 40
  checkpoint_every: 200
  model: {arch: minkunet14, width: 0.5, voxel_size: 0.4}
  data: {train_scans: 2, eval_scans: 8}
axes:
  - cases:
      - {label: "MinkUNet14 w0.5 0.4 m, 2 scans", noise.ratio: 0.0}
      - {label: "MinkUNet14 w0.5 0.4 m, 2 scans", noise.ratio: 0.5, loss.class_weights: noisy}
seeds: [0]
report: {layout: table2, columns: [label, noise.ratio, loss.class_weights]}
