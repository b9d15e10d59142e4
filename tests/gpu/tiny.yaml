# The GPU build end to end on a software Vulkan device (tests/gpu/run.sh): DGLSS at 10 % noise
# for 3 steps on 2 training scans at 2 m voxels (about 1,500 voxels a scan instead of 28,000 at
# the paper's 0.2 m, so that lavapipe, a CPU running Vulkan, finishes in seconds), scored on 2
# scans of two targets. Not a result: a check that the GPU path trains and scores as the CPU does.
name: gpu-tiny
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-poss]
base:
  method: dglss
  noise.ratio: 0.1
  steps: 3
  checkpoint_every: 3
  eval_every: 0
  model: {voxel_size: 2.0}
  data: {train_scans: 2, eval_scans: 2}
seeds: [0]
report: {layout: table2}
