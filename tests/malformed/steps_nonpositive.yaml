name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
axes:
  - product: {steps: [0, -5, 10]}
