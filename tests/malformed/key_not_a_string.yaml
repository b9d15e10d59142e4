name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
base:
  [a, b]: 1
  7: 2
