name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
base:
  method: "dune
seeds: [0]
