# The sweep of the partition test: three tiny DGLSS runs. The first is cut off mid-training and
# finished elsewhere; the others are left for the cut-off trainer to take once it rejoins.
name: partition
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-poss]
base:
  method: dglss
  noise.ratio: 0.1
  steps: 16
  checkpoint_every: 2
  model.width: 0.125
  model.voxel_size: 0.4
  data.train_scans: 2
  data.eval_scans: 1
seeds: [0, 1, 2, 3, 4, 5]
report: {layout: table2}
