name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
base:
  noise.ratio: 1.5
axes:
  - product: {noise.ratio: [0.1, -0.2, .nan]}
