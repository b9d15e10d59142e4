name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
axes:
  - cases:
      - {method: dglss, branch: strong}
