name: bad
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
base:
  steps: 0
  method: dunne
