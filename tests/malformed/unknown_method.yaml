name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
base:
  method: dunee
axes:
  - cases:
      - {method: mystery}
