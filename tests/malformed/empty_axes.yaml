name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
axes:
  - cases: []
  - product: {}
  - zip: {}
