# The sweep of the chaos soak: six tiny DGLSS runs (two noise ratios × three seeds) that train in
# seconds, checkpoint every other step and evaluate on two targets, so that random kills land in
# training, in checkpoint uploads, in resumes and in evaluations.
name: chaos
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-poss]
base:
  method: dglss
  steps: 14
  checkpoint_every: 2
  model.width: 0.125
  model.voxel_size: 0.4
  data.train_scans: 2
  data.eval_scans: 4
axes:
  - product:
      noise.ratio: [0.0, 0.1]
seeds: [0, 1, 2]
report: {layout: table2}
