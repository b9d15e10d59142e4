# Can the candidate networks fit noisy labels at all? (issue "the benchmark shows the paper's
# effects", items 1 and 4.) bench/learning_curves*.yaml found no memorisation: at 50 % noise the
# training loss stayed at the noise floor. This sweep removes what stands between a network and
# its training labels as far as the method allows: bench/learning_curves_2scans.yaml's MinkUNet14
# at width 0.5 and 0.4 m on one training scan (1,000 steps are 1,000 epochs), a constant learning
# rate, no weight decay; DGLSS at 50 % noise (noisy-label weights) and clean. If the 50 % run's
# L_wce still does not fall below the floor here, these networks cannot memorise symmetric voxel
# noise on the synthetic domains at any schedule this box can run, and no `small` profile will
# show the regime.
# Run with bench/learning_curves.sh bench/memorisation_capacity.yaml /tmp/lc/capacity.
name: memorisation-capacity
profile: small
source: synthetic-kitti
targets: [synthetic-kitti]
base:
  method: dglss
  noise: {kind: symmetric}
  steps: 1000
  eval_every: 100
  checkpoint_every: 500
  optimizer: {schedule: constant, weight_decay: 0.0}
  model: {arch: minkunet14, width: 0.5, voxel_size: 0.4}
  data: {train_scans: 1, eval_scans: 8}
axes:
  - cases:
      - {noise.ratio: 0.5, loss.class_weights: noisy}
      - {noise.ratio: 0.0}
seeds: [0]
report: {layout: table2, columns: [noise.ratio, loss.class_weights]}
