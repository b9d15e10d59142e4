# The sweep of the fault tests: two tiny DGLSS runs that train in seconds, checkpoint often, and
# evaluate on two targets, so a kill always lands between checkpoints of a run in flight.
name: faults
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-poss]
base:
  method: dglss
  noise.ratio: 0.1
  steps: 12
  checkpoint_every: 2
  model.width: 0.125
  model.voxel_size: 0.4
  data.train_scans: 2
  data.eval_scans: 1
seeds: [0, 1]
report: {layout: table2}
