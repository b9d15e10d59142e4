# The sweep of the Slurm test (tests/slurm/run.sh): one tiny DGLSS run that trains long enough
# (tens of seconds on one core, debug build) for the test to preempt its trainer mid-run,
# checkpointing every 10 steps, then evaluated on two targets.
name: slurm-preempt
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-poss]
base:
  method: dglss
  noise.ratio: 0.1
  steps: 160
  checkpoint_every: 10
  model.width: 0.125
  model.voxel_size: 0.4
  data.train_scans: 4
  data.eval_scans: 2
seeds: [0]
report: {layout: table2}
