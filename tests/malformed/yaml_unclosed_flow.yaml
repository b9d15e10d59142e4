name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
axes:
  - cases:
      - {label: a, method: dune
seeds: [0]
