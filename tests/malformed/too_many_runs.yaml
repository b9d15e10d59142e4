name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
axes:
  - product: {steps: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10], batch: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]}
  - product: {checkpoint_every: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10], model.width: [0.25, 0.5]}
seeds: 10000
