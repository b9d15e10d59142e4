name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
axes:
  - zip: {model.width: [0.5, 1.0], model.arch: [minkunet18]}
