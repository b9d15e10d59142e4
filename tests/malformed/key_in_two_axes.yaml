name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
axes:
  - product: {method: [dune, dglss]}
  - cases:
      - {method: dune}
