# The sweep of the evaluator partition test: two tiny runs trained one after the other, each
# evaluated on many scans of one target, so that an evaluator is cut off mid-inference while the
# second run keeps the sweep going.
name: partition-eval
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
base:
  method: dglss
  noise.ratio: 0.1
  steps: 8
  checkpoint_every: 2
  model.width: 0.125
  model.voxel_size: 0.4
  data.train_scans: 2
  data.eval_scans: 16
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
report: {layout: table2}
