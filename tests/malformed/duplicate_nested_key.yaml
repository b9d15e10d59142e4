name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
base:
  noise: {ratio: 0.1, kind: symmetric, ratio: 0.2}
  method: dune
  method: dglss
